"""What each of the context-free expert's three training decisions is worth, on real NGSIM (docs/profiles.md).

    .venv/bin/python benchmarks/ablate_context_free.py [--out out/ablate] [--variants ...] [--jobs 2]

Variants, each a full `train` on the same cached samples (seed 0) with one decision undone:
- `shipped`: the bundled experts (flash_ros/models), not retrained;
- `speed-level`: `train --speed-level` (the context-free expert reads the speed level too);
- `stream-mean`: `train --keep-stream-mean` (it learns each recording's mean residual too);
- `raw-only`: `train --smooth-frames` (no smoothed copies of the real subset).
Each is evaluated (protocol mode, each vehicle alone, the shipped calibration.json) on
- the real US-101 subset's *validation* vehicles, stride 10;
- its test vehicles, stride 10 (the README row);
- the real I-80 scene, every vehicle x 21 prediction times (the README row).
Prints one Markdown table (RMSE of the most likely trajectory at 1-5 s and RMSE@5s / CV@5s); JSON per run under
--out. A variant's model folder is reused if it exists (`--retrain`: train anyway). About 8 min per retrained
variant on the 2-core machine. Needs `make replica` and train's sample cache.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NGSIM = ROOT.parent / 'shared' / 'ngsim'
US101 = NGSIM / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
I80 = NGSIM / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'
MODELS = ROOT / 'flash_ros' / 'models'

VARIANTS = {'shipped': None, 'speed-level': ['--speed-level'], 'stream-mean': ['--keep-stream-mean'],
            'raw-only': ['--smooth-frames']}
SETS = (('US-101 val, alone', [US101], ['--split', 'val', '--stride', '10', '--isolate']),
        ('US-101 test, alone', [US101], ['--split', 'test', '--stride', '10', '--isolate']),
        ('I-80 scene, alone', [I80], ['--split', 'all', '--stride', '1', '--full-horizon', '--isolate']))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'ablate')
    p.add_argument('--variants', nargs='*', default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument('--jobs', default='2')
    p.add_argument('--retrain', action='store_true', help='train a variant again although its folder has a model')
    args = p.parse_args()
    py = sys.executable
    rows = []
    for name in args.variants:
        model = MODELS
        if VARIANTS[name] is not None:
            model = args.out / name / 'models'
        if VARIANTS[name] is not None and (args.retrain or not (model / 'expert_19.npz').is_file()):
            cmd = [py, '-m', 'flash_ros.cli.train', '--replica', str(ROOT / 'data' / 'replica'), '--us101', str(US101),
                   '--out', str(model), '--jobs', args.jobs, *VARIANTS[name]]
            print(' '.join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            shutil.copy(MODELS / 'calibration.json', model / 'calibration.json')
        for label, inputs, opts in SETS:
            js = args.out / name / f'{label.split(",")[0].replace(" ", "_").lower()}_{opts[1]}.json'
            js.parent.mkdir(parents=True, exist_ok=True)
            cmd = [py, '-m', 'flash_ros.cli.evaluate', *map(str, inputs), '--run', '--mode', 'protocol', '--jobs',
                   args.jobs, '--quiet', '--json', str(js), '--methods', 'flash,cv', '--set', f'model_dir={model}',
                   *opts]
            print(' '.join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, check=True, cwd=ROOT)
            m = json.loads(js.read_text())['methods']
            rows.append((name, label, m['flash']['rmse'], m['cv']['rmse']))
    print('| variant | real set | Flash RMSE 1 / 2 / 3 / 4 / 5 s | CV 1 / 2 / 3 / 4 / 5 s | RMSE@5s / CV |')
    print('|---|---|---|---|---|')
    for name, label, f, c in rows:
        print(f'| {name} | {label} | ' + ' / '.join(f'{v:.3f}' for v in f) + ' | '
              + ' / '.join(f'{v:.3f}' for v in c) + f' | {f[-1] / c[-1]:.3f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
