"""Every real-NGSIM table of the README in one command: Flash against the textbook CV on the same windows.

    .venv/bin/python benchmarks/eval_real.py [--out out/eval/real] [--set NAME=VALUE ...] [--jobs 2]

Runs `evaluate` (protocol mode) on
- the real US-101 subset, test split, stride 10, each vehicle alone (`--isolate`);
- the same test vehicles, each with its leader reconstructed from Space_Headway (`--leaders-from-headway`);
- the real I-80 scene, every vehicle x 21 prediction times, full horizon, each vehicle alone;
- the three real US-101 ego scenes, stride 1, the egos scored, every vehicle predicted together
  (`--targets ego`; positions smoothed at the source);
writes each JSON (and its plots, plots_<set>/) under --out and prints one Markdown table (RMSE of the most
likely trajectory at 1-5 s and RMSE@5s / CV@5s), then the change-lane stratum of each set at 5 s.
CV is the wire velocity = the last-frame difference of the
recorded positions, i.e. the textbook CV (docs/evaluation.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NGSIM = ROOT.parent / 'shared' / 'ngsim'
US101 = NGSIM / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
I80 = NGSIM / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'
EGO = [NGSIM / 'us101' / 'ego_scenes' / f'us101_ego_scene_{k}.csv.gz' for k in (8, 9, 320)]

SETS = (
    ('us101_alone', 'US-101 subset, 49 test vehicles, each alone', [US101],
     ['--split', 'test', '--stride', '10', '--isolate']),
    ('us101_leaders', 'US-101 subset, the same test vehicles, each with its reconstructed leader', [US101],
     ['--split', 'test', '--stride', '10', '--leaders-from-headway']),
    ('i80_alone', 'I-80 scene, 200 vehicles x 21 prediction times, each alone', [I80],
     ['--split', 'all', '--stride', '1', '--full-horizon', '--isolate']),
    ('ego', 'US-101 ego scenes, the 3 egos scored, every vehicle together (source-smoothed positions)', EGO,
     ['--split', 'all', '--stride', '1', '--targets', 'ego']),
)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'eval' / 'real')
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE')
    p.add_argument('--jobs', default='2')
    p.add_argument('--only', nargs='*', default=None, help='names of the sets to run (default: all)')
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, label, inputs, opts in SETS:
        if args.only and name not in args.only:
            continue
        js = args.out / f'{name}.json'
        cmd = [sys.executable, '-m', 'flash_ros.cli.evaluate', *map(str, inputs), '--run', '--mode', 'protocol',
               '--jobs', args.jobs, '--quiet', '--json', str(js), '--plots', str(args.out / f'plots_{name}'),
               '--title', f'Real NGSIM: {label}', *opts]
        for s in args.set:
            cmd += ['--set', s]
        print(' '.join(cmd), file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True, cwd=ROOT)
        doc = json.loads(js.read_text())
        rows.append((label, doc))
    print('| real set | windows | method | 1 s | 2 s | 3 s | 4 s | 5 s | RMSE@5s / CV |')
    print('|---|---|---|---|---|---|---|---|---|')
    for label, doc in rows:
        m = doc['methods']
        cv5 = m['cv']['rmse'][-1]
        for i, meth in enumerate(('flash', 'cv', 'da')):
            r = m[meth]['rmse']
            first = f'{label} | {doc["windows"]:,}' if i == 0 else ' | '
            print(f'| {first} | {meth} | ' + ' | '.join(f'{v:.2f}' for v in r) + f' | {r[-1] / cv5:.3f} |')
    print('\n| change-lane stratum | windows | Flash @5s | CV @5s | DA @5s | Flash / CV |')
    print('|---|---|---|---|---|---|')
    for label, doc in rows:
        st = doc['strata']['change_lane']
        if not st['windows']:
            continue
        r5 = {meth: st['methods'][meth]['rmse'][-1] for meth in ('flash', 'cv', 'da')}
        print(f'| {label} | {st["windows"]:,} | {r5["flash"]:.2f} | {r5["cv"]:.2f} | {r5["da"]:.2f} | '
              f'{r5["flash"] / r5["cv"]:.3f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
