"""Benchmark: training all 20 motion-profile experts on the replica training split of all six files.

    .venv/bin/python benchmarks/bench_profiles_train.py [--jobs 2] [--cache data/profiles]

Needs the full replica (make replica) and builds / reuses the sample cache of `train`
(sample extraction is timed separately). Trains into a temporary folder with the
shipped settings (follow 1024 x 10 epochs, change 32 x 20 epochs, lr 1e-3, seed 0) on
the replica training samples only (the real US-101 subset is excluded here) and prints
wall time, samples x epochs per second and the load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.learning.samples import Samples, load_sources  # noqa: E402
from flash_ros.learning.training import TrainSettings, fit_baselines, train_collection  # noqa: E402
from flash_ros.profiles.experts import ProfileModel  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument('--replica', type=Path, default=ROOT / 'data' / 'replica')
    p.add_argument('--cache', type=Path, default=ROOT / 'data' / 'profiles')
    p.add_argument('--jobs', type=int, default=2)
    args = p.parse_args()
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    sources = load_sources(args.replica, None, args.cache, follow_stride=10, change_stride=5)
    t_data = time.perf_counter() - t0
    train = Samples.concat([s.of_split('train') for s in sources.values()])
    val = Samples.concat([s.of_split('val') for s in sources.values()])
    ti, vi = train.inputs, val.inputs
    t1 = time.perf_counter()
    experts = train_collection(ti.x, train.dist, ti.change, ti.n_front, ti.n_side, vi.x, val.dist, vi.change,
                               vi.n_front, vi.n_side, TrainSettings(1024, 10), TrainSettings(32, 20), jobs=args.jobs)
    wall = time.perf_counter() - t1
    b = fit_baselines(ti.speed, ti.accel, train.dist)
    with tempfile.TemporaryDirectory() as d:
        ProfileModel(experts, b).save(d)
        size_kb = sum(f.stat().st_size for f in Path(d).iterdir()) / 1024
    trained = [e for e in experts if 'fallback_of' not in e.card]
    se = sum(e.card['train_samples'] * e.card['epochs'] for e in trained)
    se_f = sum(e.card['train_samples'] * e.card['epochs'] for e in trained if e.card['family'] == 'follow-lane')
    busy_f = sum(e.card['train_seconds'] for e in trained if e.card['family'] == 'follow-lane')
    busy_c = sum(e.card['train_seconds'] for e in trained if e.card['family'] == 'change-lane')
    print(f'samples: {len(train)} train ({int(ti.change.sum())} change-lane), {len(val)} val; '
          f'sample cache/extraction {t_data:.1f} s')
    print(f'trained {len(trained)} experts in {wall:.1f} s wall with {args.jobs} processes; '
          f'{se} samples x epochs = {se / wall:.0f} per s wall')
    print(f'per-expert busy time: follow {busy_f:.1f} s ({se_f / max(busy_f, 1e-9):.0f} sample-epochs/s), '
          f'change {busy_c:.1f} s ({(se - se_f) / max(busy_c, 1e-9):.0f} sample-epochs/s)')
    print(f'model size {size_kb:.0f} KB; load average {load0:.2f} at start, {os.getloadavg()[0]:.2f} at end, '
          f'{os.cpu_count()} cores')
    return 0


if __name__ == '__main__':
    sys.exit(main())
