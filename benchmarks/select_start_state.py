"""The causal start-state estimators, chosen on the validation vehicles of the real US-101 subset.

    .venv/bin/python benchmarks/select_start_state.py [--yaw-frames 3 5 10 15 20] [--accel-spans 0.5 1 1.5 2]

Two choices, each scored on real NGSIM (US-101 subset, protocol split *val*, stride 10, each
vehicle alone, protocol mode) and never on the test vehicles:
- `data.kinematics.YAW_FRAMES`: the frames of front displacement the converter's heading is
  taken over. The heading moves NGSIM's front centre to the vehicle centre, so its noise enters
  the centre's last-frame velocity: scored by the RMSE of constant velocity (the wire velocity)
  at 1-5 s.
- `core.history.ACCEL_SPAN`: the span of the predictor's quadratic acceleration fit: scored by
  the RMSE of decaying acceleration (the baseline that uses nothing but that acceleration).
Prints one table per choice (the chosen value is the lowest mean RMSE over 1-5 s).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.data import kinematics  # noqa: E402
from flash_ros.evaluation import evaluator as E  # noqa: E402
from flash_ros.motion import history  # noqa: E402


def rmse_of(path: Path, method: str) -> np.ndarray:
    scenes = E.scenes_from_ngsim(path, site='us101')
    ev = E.evaluate_scenes(scenes, methods=(method,), mode='protocol', split='val', stride=10, isolate=True,
                           jobs=2, progress=False)
    return np.asarray(ev.report()['methods'][method]['rmse'])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--us101', type=Path,
                   default=ROOT.parent / 'shared' / 'ngsim' / 'us101' / 'us101_subset_0750am-0805am.csv.gz')
    p.add_argument('--yaw-frames', type=int, nargs='+', default=[3, 5, 10, 15, 20])
    p.add_argument('--accel-spans', type=float, nargs='+', default=[0.5, 1.0, 1.5, 2.0])
    args = p.parse_args()
    print('real NGSIM US-101 subset, validation vehicles, stride 10, each vehicle alone, protocol mode')
    rows = []
    for k in args.yaw_frames:
        kinematics.YAW_FRAMES = k
        rows.append((k, rmse_of(args.us101, 'cv')))
        print(f'YAW_FRAMES {k:3d}: CV RMSE 1-5 s ' + ' '.join(f'{v:.3f}' for v in rows[-1][1]), flush=True)
    best = min(rows, key=lambda r: r[1].mean())[0]
    print(f'chosen YAW_FRAMES = {best}')
    kinematics.YAW_FRAMES = best
    rows = []
    for s in args.accel_spans:
        history.ACCEL_SPAN = s
        rows.append((s, rmse_of(args.us101, 'da')))
        print(f'ACCEL_SPAN {s:4.1f} s: DA RMSE 1-5 s ' + ' '.join(f'{v:.3f}' for v in rows[-1][1]), flush=True)
    print(f'chosen ACCEL_SPAN = {min(rows, key=lambda r: r[1].mean())[0]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
