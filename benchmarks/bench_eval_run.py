"""Benchmark: `evaluate BAG --run` on a 15-minute bag (issue 8: <= 60 s on this machine).

Builds the bag once (out/bench/<name>, from data/replica, simulated: `make replica`), then
times the whole `evaluate` command (bag decoding, predictor runs of Flash, CV and DA,
scoring, report) as a subprocess, for each mode given. Prints one Markdown table row per run;
the figures in docs/BENCHMARKS.md `## eval` come from this script.

    python benchmarks/bench_eval_run.py [--file trajectories-0750am-0805am.txt.gz] [--modes stream protocol]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout's flash_ros, also without install/setup.sh


def ensure_bag(replica: Path, name: str) -> Path:
    src = replica / name
    if not src.exists():
        raise SystemExit(f'bench_eval_run: {src} not found (make replica)')
    from flash_ros.evaluation.evaluator import guess_site
    site = guess_site(name)
    out = ROOT / 'out' / 'bench' / name.replace('.txt.gz', '')
    if not (out / 'metadata.yaml').exists():
        from flash_ros.cli.ngsim_to_bag import convert
        convert([src], out, site=site, data='simulated replica', overwrite=True, progress=False,
                log=lambda *_: None)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--replica', type=Path, default=ROOT / 'data' / 'replica')
    ap.add_argument('--file', default='trajectories-0750am-0805am.txt.gz')
    ap.add_argument('--modes', nargs='+', default=['stream', 'protocol'])
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--stride', type=int, default=10)
    args = ap.parse_args()
    bag = ensure_bag(args.replica, args.file)
    print('| bag | mode | stride | windows | frames | agents/frame | wall s | flash ms/step | cv | da |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for mode in args.modes:
        out = ROOT / 'out' / 'bench' / f'eval_{mode}.json'
        cmd = [sys.executable, '-m', 'flash_ros.cli.evaluate', str(bag), '--run', '--mode', mode, '--split', 'test',
               '--stride', str(args.stride), '--jobs', str(args.jobs), '--json', str(out), '--quiet']
        t0 = time.perf_counter()
        env = {**os.environ, 'PYTHONHASHSEED': '0', 'PYTHONPATH': str(ROOT)}
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stderr[-3000:], file=sys.stderr)
            return 1
        doc = json.loads(out.read_text())
        rt = doc['runtime']
        frames = rt['cv']['steps'] if mode == 'stream' else None
        print(f'| {bag.name} | {mode} | {args.stride} | {doc["windows"]} | {frames or "-"} | '
              f'{rt["flash"]["agents_per_step"]:.0f} | {wall:.1f} | {rt["flash"]["ms_per_step"]:.2f} | '
              f'{rt["cv"]["ms_per_step"]:.2f} | {rt["da"]["ms_per_step"]:.2f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
