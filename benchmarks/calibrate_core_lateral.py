"""Calibrate the lateral position sd of the trajectories, sd(t) = lateral_sigma0 + lateral_sigma_rate * t,
on the validation split of a recording.

    .venv/bin/python benchmarks/calibrate_core_lateral.py data/replica/trajectories-0750am-0805am.txt.gz \
        --site us101 [--minutes 5] [--stride 10]

How: the Predictor (method flash) runs over every frame in time order (it needs the
continuity); at every `stride`-th frame, for every validation vehicle (protocol split of
the file) with a future, the error of each goal's trajectory at t = 0.5, 1, ..., 5 s is
split into the component along the trajectory's heading and the one across it. The
cross-track errors of the goals, weighted by their posterior (the covariance belongs
to each goal's trajectory of a mixture), give a weighted RMS per horizon, and a
weighted least-squares line through them (weights = sample counts) gives sigma0 and
rate. Prints the figures; it edits nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import PredictorConfig  # noqa: E402
from flash_ros.data.ngsim import frames, read_ngsim  # noqa: E402
from flash_ros.data.protocol import split_of  # noqa: E402
from flash_ros.predictor import Predictor  # noqa: E402

HORIZONS = np.arange(0.5, 5.01, 0.5)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('path', type=Path)
    ap.add_argument('--site', default='us101')
    ap.add_argument('--minutes', type=float, default=5.0,
                    help='minutes of frames, from 20 s before the first validation vehicle')
    ap.add_argument('--stride', type=int, default=10)
    args = ap.parse_args(argv)
    rows = read_ngsim(args.path, site=args.site).rows
    t_first = float(rows['t'].min())
    val_ids = np.unique(rows['vehicle'])[split_of(np.unique(rows['vehicle']), rows['vehicle'].max()) == 'val']
    # validation ids are a block of the numbering (by first appearance): start 20 s before the first of them
    t_start = max(float(rows['t'].min()), float(rows['t'][np.isin(rows['vehicle'], val_ids)].min()) - 20.0)
    rows = rows[(rows['t'] >= t_start) & (rows['t'] <= t_start + 60.0 * args.minutes + max(HORIZONS))]
    key = rows['vehicle'].astype(np.int64) * 100_000 + rows['frame']
    order = np.argsort(key)
    skey = key[order]
    p = Predictor(PredictorConfig(site=args.site))
    sq = np.zeros(HORIZONS.size)
    wsum = np.zeros(HORIZONS.size)
    count = np.zeros(HORIZONS.size, dtype=np.int64)
    for i, fr in enumerate(frames(rows)):
        if fr.stamp > t_start + 60.0 * args.minutes:
            break
        pred = p.step(fr)
        if i % args.stride or i < 30:
            continue
        tab = pred.table[np.isin(pred.table['id'], val_ids)]
        frame_no = int(round((fr.stamp - float(rows['t'].min())) / 0.1)) + int(rows['frame'].min())
        for h, hz in enumerate(HORIZONS):
            sel = tab[np.abs(tab['t'] - hz) < 1e-3]
            k = sel['id'].astype(np.int64) * 100_000 + frame_no + int(round(hz / 0.1))
            pos = np.minimum(np.searchsorted(skey, k), skey.size - 1)
            ok = skey[pos] == k
            truth = rows[order[pos[ok]]]
            s = sel[ok]
            ex, ey = truth['x'] - s['x'], truth['y'] - s['y']
            cross = -ex * np.sin(s['yaw']) + ey * np.cos(s['yaw'])
            w = s['probability'].astype(np.float64)
            sq[h] += np.sum(w * cross ** 2)
            wsum[h] += w.sum()
            count[h] += np.unique(s['id']).size
    rms = np.sqrt(sq / np.maximum(wsum, 1e-12))
    a = np.stack([np.ones_like(HORIZONS), HORIZONS], axis=1) * np.sqrt(count)[:, None]
    sigma0, rate = np.linalg.lstsq(a, rms * np.sqrt(count), rcond=None)[0]
    print(f'data: {args.path.name} ({args.minutes:g} min from t0+{t_start - t_first:.0f} s, validation vehicles, '
          f'stride {args.stride})')
    for hz, r, c in zip(HORIZONS, rms, count, strict=True):
        print(f'  t={hz:.1f}s  cross-track RMS {r:.3f} m  ({c} samples)')
    print(f'fit: lateral_sigma0 = {sigma0:.3f} m, lateral_sigma_rate = {rate:.3f} m/s')


if __name__ == '__main__':
    main()
