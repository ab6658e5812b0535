"""How many times `train` repeats the real US-101 training samples (`--real-weight`), chosen on validation data.

    .venv/bin/python benchmarks/select_real_weight.py [--weights 1 3 10 30 100]

The 0-front follow expert trains on every follow-lane sample (the paper's augmentation):
511 k simulated replica samples and 7.9 k real US-101 ones. For each weight it trains that
expert alone with the shipped settings (batch 1024, 10 epochs, seed 0) and scores it on the
*validation* vehicles (protocol split) of the real subset (real NGSIM, each vehicle taken as
alone) and on the replica's 0-front validation samples (simulated): RMSE of the distance at
5 s and mean NLL. The test split is not looked at. Needs `make replica` and the sample cache
of `train` (data/profiles).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.learning.samples import Samples, load_sources  # noqa: E402
from flash_ros.learning.training import TrainSettings, fit_expert  # noqa: E402
from flash_ros.profiles.experts import cv_mean, gaussian_nll  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--replica', type=Path, default=ROOT / 'data' / 'replica')
    p.add_argument('--us101', type=Path,
                   default=ROOT.parent / 'shared' / 'ngsim' / 'us101' / 'us101_subset_0750am-0805am.csv.gz')
    p.add_argument('--cache', type=Path, default=ROOT / 'data' / 'profiles')
    p.add_argument('--weights', type=int, nargs='+', default=[1, 3, 10, 30, 100])
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    np.seterr(all='ignore')
    src = load_sources(args.replica, args.us101, args.cache, follow_stride=10, change_stride=5)
    real = [s for k, s in src.items() if k.startswith('real')]
    rep = [s for k, s in src.items() if k.startswith('replica')]

    def follow(parts, split):
        s = Samples.concat([x.of_split(split) for x in parts])
        return s.take(~s.inputs.change)

    r_train, r_val = follow(real, 'train'), follow(real, 'val')
    p_train, p_val = follow(rep, 'train'), follow(rep, 'val')
    p_val0 = p_val.take(p_val.inputs.n_front == 0)
    es_val = Samples.concat([p_val.take(np.arange(min(len(p_val), 20000))), r_val])  # early stopping, as train
    print(f'real train {len(r_train)}, real val {len(r_val)}; replica train {len(p_train)}, 0-front val {len(p_val0)}')
    print('| real weight | real share | real val RMSE@5s (CV) | real val MNLL | replica 0-front val RMSE@5s (CV) '
          '| replica MNLL |')
    print('|---|---|---|---|---|---|')
    for w in args.weights:
        tr = Samples.concat([p_train] + [r_train] * w)
        e = fit_expert(0, tr.inputs.x, tr.dist, es_val.inputs.x, es_val.dist, TrainSettings(1024, 10))
        cells = []
        for s in (r_val, p_val0):
            mu, var = e.predict(s.inputs.x)
            cv = cv_mean(s.inputs.speed)
            cells.append(f'{np.sqrt(((mu - s.dist)[:, 4] ** 2).mean()):.2f} '
                         f'({np.sqrt(((cv - s.dist)[:, 4] ** 2).mean()):.2f})')
            cells.append(f'{gaussian_nll(s.dist, mu, var).mean():.3f}')
        share = w * len(r_train) / (w * len(r_train) + len(p_train))
        print(f'| {w} | {share:.1%} | ' + ' | '.join(cells) + ' |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
