"""`calibrate`: fit the per-horizon covariance scale of Flash on validation vehicles and write calibration.json.

    calibrate ../shared/ngsim/us101/us101_subset_0750am-0805am.csv.gz --model-dir flash_ros/models

Runs Flash with the covariances unscaled (`trajectory.calibrated: false`) in protocol
mode on the validation split (default: the real US-101 subset, each vehicle alone),
takes the squared Mahalanobis distance of the truth under the most likely goal's
covariance at 1..5 s, and picks per horizon the scale s_h whose ellipse holds 95 % of
the validation truths (flash_ros.evaluation.calibration.fit_scale). The file goes into
the model folder, beside the experts it was fitted for: re-run this after every retrain.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog='calibrate', description=__doc__.split('\n')[0])
    p.add_argument('inputs', nargs='+', help='NGSIM file(s) or bag(s) with validation vehicles')
    p.add_argument('--model-dir', type=Path, default=None, help='expert folder (default: the bundled weights); '
                   'calibration.json is written there')
    p.add_argument('--split', default='val', choices=('val', 'train', 'all'), help='split fitted on (default val)')
    p.add_argument('--stride', type=int, default=10)
    p.add_argument('--no-isolate', action='store_true', help='predict the vehicles together (default: each alone, '
                   'as the US-101 subset needs)')
    p.add_argument('--target', type=float, default=0.95, help='coverage of the 95 %% ellipse to reach (default 0.95)')
    p.add_argument('--jobs', type=int, default=2)
    p.add_argument('--set', action='append', default=[], metavar='NAME=VALUE', help='predictor parameter override')
    p.add_argument('--dry-run', action='store_true', help='print the fit, write nothing')
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from flash_ros.cli.evaluate import _config, _input_errors, load_scenes
    from flash_ros.evaluation import calibration
    from flash_ros.evaluation.evaluator import evaluate_scenes
    from flash_ros.motion.calibration import CALIBRATION_FILE
    from flash_ros.profiles.experts import BUNDLED_DIR
    if not 0.5 < args.target < 1.0:
        print(f'calibrate: --target must be in (0.5, 1), got {args.target}', file=sys.stderr)
        return 2
    model_dir = args.model_dir or BUNDLED_DIR
    ns = argparse.Namespace(set=list(args.set) + ['trajectory.calibrated=false', f'model_dir={model_dir}'],
                            config=None, inputs=args.inputs, site=None, data=None)
    t0 = time.perf_counter()
    try:
        cfg = _config(ns)
        scenes = load_scenes(ns)
        ev = evaluate_scenes(scenes, methods=['flash'], cfg=cfg, mode='protocol', split=args.split,
                             stride=args.stride, isolate=not args.no_isolate, jobs=args.jobs, progress=False)
    except _input_errors() as exc:
        print(f'calibrate: {exc}', file=sys.stderr)
        return 2
    common = ev.common()
    d2 = ev.scores['flash'].d2[common]
    if not np.isfinite(d2).any():
        print('calibrate: no scored windows to fit on', file=sys.stderr)
        return 2
    scale = calibration.fit_scale(d2, args.target)
    before = calibration.coverage(d2, calibration.Q95)
    after = calibration.coverage(d2 / scale ** 2, calibration.Q95)
    doc = {'cov_scale': [round(float(v), 4) for v in scale], 'horizons_s': [1, 2, 3, 4, 5],
           'fitted_on': {'inputs': [s.name for s in scenes], 'data': sorted({s.data for s in scenes}),
                         'split': args.split, 'stride': args.stride, 'isolate': not args.no_isolate,
                         'windows': int(common.sum()), 'reached': [int(v) for v in np.isfinite(d2).sum(axis=0)]},
           'target_coverage_95': args.target,
           'coverage_95_before': [round(float(v), 4) for v in before],
           'coverage_95_after': [round(float(v), 4) for v in after],
           'command': 'calibrate ' + ' '.join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])),
           'seconds': round(time.perf_counter() - t0, 1)}
    print(json.dumps(doc, indent=1))
    if not args.dry_run:
        out = Path(model_dir) / CALIBRATION_FILE
        out.write_text(json.dumps(doc, indent=1) + '\n')
        print(f'calibrate: wrote {out}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
