"""Benchmark: lane_at + extract_goals for one frame of 200 agents (target <= 2 ms on one core).

    .venv/bin/python benchmarks/bench_map_goals.py [--shared ../shared/ngsim] [--repeat 2000]

Frames:
- us101 (simulated replica): 200 rows drawn without replacement from the
  committed 2-minute replica sample (vehicles of several frames, so every lane,
  ramp and the weave are represented);
- i80 (real NGSIM): frame 180 of the real 200-vehicle I-80 scene.
Also times table building (once per map and config) and map loading.
Prints a Markdown table for docs/BENCHMARKS.md (## map), with the load average:
on a shared machine the minimum is the closest to the uncontended time.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from flash_ros.config import GoalConfig  # noqa: E402
from flash_ros.data.ngsim import read_ngsim  # noqa: E402
from flash_ros.frame import AgentState  # noqa: E402
from flash_ros.map.goals import build_tables, extract_goals  # noqa: E402
from flash_ros.map.roadmap import RoadMap  # noqa: E402


def agents_of(r: np.ndarray) -> AgentState:
    return AgentState(id=r['vehicle'].astype(np.uint32), x=r['x'].astype(float), y=r['y'].astype(float),
                      yaw=r['yaw'].astype(float), speed=r['speed'].astype(float), accel=r['accel'].astype(float),
                      length=r['length'].astype(float), width=r['width'].astype(float), cls=r['cls'].astype(np.uint8),
                      lane=np.zeros(len(r), np.int64))


def timed(fn, repeat: int) -> np.ndarray:
    for _ in range(20):
        fn()
    out = np.empty(repeat)
    for i in range(repeat):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--shared', type=Path, default=Path(__file__).resolve().parents[2] / 'shared' / 'ngsim')
    ap.add_argument('--repeat', type=int, default=2000)
    args = ap.parse_args()
    cfg = GoalConfig()
    cases = []
    rows = read_ngsim(args.shared / 'replica' / 'sample-us101-0750am-0752am.txt.gz', site='us101').rows
    pick = np.random.default_rng(0).choice(len(rows), 200, replace=False)
    cases.append(('us101', 'replica sample (simulated), 200 rows', rows[np.sort(pick)]))
    rows = read_ngsim(args.shared / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz', site='i80').rows
    cases.append(('i80', 'real NGSIM scene, frame 180', rows[rows['frame'] == 180]))

    print(f'machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
          f'numpy {np.__version__}, one thread; repeat {args.repeat}')
    print(f'load average before: {os.getloadavg()[0]:.1f}')
    print('| site | frame | agents | goals | lane_at ms (min / median / p90) | extract_goals ms (min / median / p90) '
          '| both ms (min / median / p90) | table build ms | map load s |')
    print('|---|---|---|---|---|---|---|---|---|')
    for site, what, r in cases:
        t0 = time.perf_counter()
        rm = RoadMap.for_site(site)
        load_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        build_tables(rm, cfg)
        build_ms = (time.perf_counter() - t0) * 1e3
        ag = agents_of(r)

        def lane_only(rm=rm, r=r):
            return rm.lane_at(r['x'], r['y'], r['yaw'])

        ag.lane = lane_only()

        def goals_only(rm=rm, ag=ag):
            return extract_goals(rm, ag, cfg)

        def both(rm=rm, ag=ag, r=r):
            ag.lane = rm.lane_at(r['x'], r['y'], r['yaw'])
            return extract_goals(rm, ag, cfg)

        n_goals = len(both())
        tl, tg, tb = timed(lane_only, args.repeat), timed(goals_only, args.repeat), timed(both, args.repeat)
        cells = ' | '.join(f'{t.min():.3f} / {np.median(t):.3f} / {np.percentile(t, 90):.3f}' for t in (tl, tg, tb))
        print(f'| {site} | {what} | {len(r)} | {n_goals} | {cells} | {build_ms:.0f} | {load_s:.2f} |')
    print(f'load average after: {os.getloadavg()[0]:.1f}')


if __name__ == '__main__':
    main()
