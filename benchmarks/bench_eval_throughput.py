"""Evaluation throughput: windows per second of `evaluate BAG --run` (protocol mode, stride 10), by --jobs.

    .venv/bin/python benchmarks/bench_eval_throughput.py [--bags B ...] [--jobs 1 2] [--stride 10] [--split S]
    .venv/bin/python benchmarks/bench_eval_throughput.py --bags data/replica/trajectories-*.txt.gz --split val

Runs the evaluate command of this checkout as a subprocess per (bag, jobs) and reports the windows it
scored, the wall time, the CPU time of the command and its workers (user + system, so the figure
the machine's other jobs distort least), and windows per wall second and per CPU second. Default data:
the two bundled **simulated replica** bags (bags/us101_replica_test_60s, bags/i80_replica_test_60s:
60 s of the test split each, 83-115 vehicles per frame); the six 15-minute replica files (NGSIM
text, `make replica`) run with `--split` (the protocol split scored; `val` keeps the test split unread).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BAGS = ('bags/us101_replica_test_60s', 'bags/i80_replica_test_60s')


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(bag: str, jobs: int, stride: int, split: str | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'report.json'
        cmd = [sys.executable, '-m', 'flash_ros.cli.evaluate', str(ROOT / bag), '--run', '--stride', str(stride),
               '--jobs', str(jobs), '--quiet', '--json', str(out), *(['--split', split] if split else [])]
        load = os.getloadavg()[0]
        c0, t0 = _children_cpu(), time.perf_counter()
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
        wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
        windows = json.loads(out.read_text())['windows']
    return {'bag': bag, 'jobs': jobs, 'windows': windows, 'wall': wall, 'cpu': cpu, 'load': load,
            'load_after': os.getloadavg()[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--bags', nargs='+', default=list(BAGS))
    ap.add_argument('--jobs', type=int, nargs='+', default=[1, 2])
    ap.add_argument('--stride', type=int, default=10)
    ap.add_argument('--split', choices=('test', 'val', 'train', 'all'), default=None,
                    help="protocol split of NGSIM-file inputs (default: evaluate's)")
    args = ap.parse_args(argv)
    total: dict[int, list[float]] = {j: [0, 0.0, 0.0] for j in args.jobs}
    print('| bag | jobs | windows | wall s | CPU s | windows / wall s | windows / CPU s | load before / after |')
    print('|---|---|---|---|---|---|---|---|')
    for bag in args.bags:
        for jobs in args.jobs:
            r = run(bag, jobs, args.stride, args.split)
            total[jobs] = [total[jobs][0] + r['windows'], total[jobs][1] + r['wall'], total[jobs][2] + r['cpu']]
            print(f"| {Path(bag).name} | {jobs} | {r['windows']} | {r['wall']:.1f} | {r['cpu']:.1f} | "
                  f"{r['windows'] / r['wall']:.0f} | {r['windows'] / r['cpu']:.0f} | "
                  f"{r['load']:.1f} / {r['load_after']:.1f} |", flush=True)
    if len(args.bags) > 1:
        for jobs, (w, wall, cpu) in total.items():
            print(f'| all {len(args.bags)} | {jobs} | {w} | {wall:.1f} | {cpu:.1f} | {w / wall:.0f} | {w / cpu:.0f} '
                  '| |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
