"""What each training decision of the context-free expert is worth on real NGSIM, at the expert level.

    .venv/bin/python benchmarks/ablate_context_free.py [--out out/ablate] [--variants ...] [--retrain]

Variants, each a full `train` on the same cached samples (seed 0) with one decision undone
(docs/profiles.md, "Decisions"):
- `shipped`: the bundled experts (flash_ros/models), not retrained;
- `speed-level`: `train --speed-level` (the context-free expert reads the speed level too);
- `stream-mean`: `train --keep-stream-mean` (it also learns each recording's mean residual);
- `raw-only`: `train --smooth-frames` (no smoothed copies of the real subset).
A variant's folder under --out is reused if it holds a model. Each model is scored on the
follow-lane samples (full 5-s future; every sample routed to its expert, as `eval_profiles`) of
- the real US-101 subset's validation and test vehicles, each vehicle alone, stride 10;
- the real I-80 scene, each vehicle alone, every frame;
- the three real US-101 ego scenes, the egos, every vehicle of the scene present, every frame
  (positions smoothed at the source).
It prints RMSE of the distance along the path at 1 and 5 s over CV's on the same samples. About 2 min
per variant to train on the 2-core machine, 1 min to score. Needs `make replica` and train's sample cache.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.data import protocol  # noqa: E402
from flash_ros.data.ngsim import read_ngsim  # noqa: E402
from flash_ros.learning.samples import Samples, build_samples  # noqa: E402
from flash_ros.map.roadmap import RoadMap  # noqa: E402
from flash_ros.profiles.experts import ProfileModel  # noqa: E402
from flash_ros.profiles.layout import HORIZONS  # noqa: E402

NGSIM = ROOT.parent / 'shared' / 'ngsim'
US101 = NGSIM / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
I80 = NGSIM / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'
EGO = [NGSIM / 'us101' / 'ego_scenes' / f'us101_ego_scene_{k}.csv.gz' for k in (8, 9, 320)]
MODELS = ROOT / 'flash_ros' / 'models'
VARIANTS = {'shipped': None, 'speed-level': ['--speed-level'], 'stream-mean': ['--keep-stream-mean'],
            'raw-only': ['--smooth-frames']}


def alone(path: Path, site: str, stride: int) -> Samples:
    """Follow-lane samples of every vehicle of the file, each built with no other vehicle present."""
    rows = read_ngsim(path, site=site).rows
    roadmap = RoadMap.for_site(site)
    split = protocol.row_split_code(rows)
    parts = []
    for v in np.unique(rows['vehicle']):
        m = rows['vehicle'] == v
        parts.append(build_samples(rows[m], roadmap, site, None, follow_stride=stride, change_stride=stride,
                                   follow_only=True, split_labels=split[m]))
    return Samples.concat(parts)


def egos(paths: list[Path]) -> Samples:
    """Follow-lane samples of the ego vehicles, every vehicle of their scene present, every frame."""
    roadmap = RoadMap.for_site('us101')
    parts = []
    for p in paths:
        tracks = read_ngsim(p, site='us101')
        s = build_samples(tracks.rows, roadmap, 'us101', None, follow_stride=1, change_stride=1, follow_only=True,
                          split_labels=np.zeros(tracks.rows.size, np.int8))
        parts.append(s.take(np.isin(s.vehicle, np.asarray(sorted(tracks.egos)))))
    return Samples.concat(parts)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'ablate')
    p.add_argument('--variants', nargs='*', default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument('--retrain', action='store_true', help='train a variant again although its folder has a model')
    p.add_argument('--jobs', default='2')
    args = p.parse_args()
    models = {}
    for name in args.variants:
        models[name] = MODELS if VARIANTS[name] is None else args.out / name / 'models'
        if VARIANTS[name] is not None and (args.retrain or not (models[name] / 'expert_19.npz').is_file()):
            cmd = [sys.executable, '-m', 'flash_ros.cli.train', '--replica', str(ROOT / 'data' / 'replica'),
                   '--us101', str(US101), '--out', str(models[name]), '--jobs', args.jobs, *VARIANTS[name]]
            print(' '.join(cmd), file=sys.stderr, flush=True)
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    us = alone(US101, 'us101', 10)
    sets = {'US-101 val, alone': us.of_split('val'), 'US-101 test, alone': us.of_split('test'),
            'I-80 scene, alone': alone(I80, 'i80', 1), 'US-101 ego scenes, egos': egos(EGO)}
    print('| variant | ' + ' | '.join(f'{k} ({len(s):,})' for k, s in sets.items()) + ' |')
    print('|---|' + '---|' * len(sets))
    for name, d in models.items():
        model = ProfileModel.load(d)
        cells = []
        for s in sets.values():
            mean, _ = model.predict(s.inputs)
            cv = s.inputs.speed[:, None] * HORIZONS
            f, c = (np.sqrt(((m - s.dist) ** 2).mean(axis=0)) for m in (mean, cv))
            cells.append(f'{f[0] / c[0]:.3f} / {f[-1] / c[-1]:.3f}')
        print(f'| {name} | ' + ' | '.join(cells) + ' |')
    print('\nCell: RMSE at 1 s / at 5 s of the distance along the path, over CV on the same samples '
          '(below 1: better than CV).')
    return 0


if __name__ == '__main__':
    sys.exit(main())
