"""Benchmark: loading a Lanelet2 map of about 10 km of lanes (target < 5 s) and `lane_at` for 200 agents (< 2 ms).

    PYTHONPATH=. taskset -c 0 .venv/bin/python benchmarks/bench_map_lanelet2.py [--repeat 2000] [--keep map.osm]

The map is generated with the lanelet2 API (flash_ros.map.lanelet2_map.LaneletBuilder): a winding
4-lane motorway, 2.4 km of alternating 200-m straights and 800-m-radius arcs of +-15 deg, nodes every
1 m on every lane line, cut into 100-m lanelets (dashed lines between lanes, solid edges), and an off-ramp
(fork from the right lane, 2 lanelets, 200 m) every 600 m: 96 + 6 lanelets, 10.2 km of lanes, 3 MB.
CPU time (time.process_time): `RoadMap.load` cold (first in the process: lanelet2 imports included)
and warm (median of 3), the goal tables (once per map and GoalConfig, as the Predictor builds them), and
`lane_at` of 200 agents at random lanes and positions (0.3 m lateral, 0.05 rad heading noise, 25 m/s).
Prints a Markdown table for docs/BENCHMARKS.md with the load average.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

WIDTH = 3.5
LANES = 4
CHUNK = 100.0


def plan_view(pieces: list[tuple[float, float]], step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Points and headings every `step` m along pieces (length, curvature) from (0, 0) heading 0."""
    k = np.concatenate([np.full(int(round(length / step)), c) for length, c in pieces])
    hdg = np.r_[0.0, np.cumsum(k * step)]
    mid = hdg[:-1] + 0.5 * k * step
    xy = np.vstack([[0.0, 0.0], np.cumsum(step * np.stack([np.cos(mid), np.sin(mid)], axis=1), axis=0)])
    return xy, hdg


def shifted(xy: np.ndarray, hdg: np.ndarray, d: float) -> np.ndarray:
    return xy + d * np.stack([-np.sin(hdg), np.cos(hdg)], axis=1)


def build(path: Path) -> Path:
    """Write the benchmark map."""
    from flash_ros.map.lanelet2_map import LaneletBuilder

    pieces = []
    for i in range(6):  # 6 x (200 m straight + 200 m arc) = 2.4 km
        pieces += [(200.0, 0.0), (200.0, (1 if i % 2 == 0 else -1) / 800.0)]
    xy, hdg = plan_view(pieces)
    b = LaneletBuilder()
    n_chunks = int(round((len(xy) - 1) / CHUNK))
    per = int(CHUNK)
    for c in range(n_chunks):
        sl = slice(c * per, (c + 1) * per + 1)
        lines = [b.way(shifted(xy[sl], hdg[sl], -WIDTH * j), 0 < j < LANES) for j in range(LANES + 1)]
        for j in range(LANES):
            b.lanelet(lines[j], lines[j + 1])
        if c % 6 == 5 and c + 1 < n_chunks:  # an off-ramp from the right lane at this chunk's end
            end = (c + 1) * per
            rxy, rhdg = plan_view([(100.0, -1.0 / 300.0), (100.0, 0.0)])
            rot = np.array([[np.cos(hdg[end]), -np.sin(hdg[end])], [np.sin(hdg[end]), np.cos(hdg[end])]])
            start = shifted(xy[end:end + 1], hdg[end:end + 1], -WIDTH * (LANES - 1))[0]
            rxy, rhdg = start + rxy @ rot.T, rhdg + hdg[end]
            for part in (slice(0, 101), slice(100, 201)):
                left, right = shifted(rxy[part], rhdg[part], 0.0), shifted(rxy[part], rhdg[part], -WIDTH)
                b.lanelet(b.way(left, False), b.way(right, False))
    return b.write(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=2000)
    ap.add_argument('--keep', type=Path, default=None, help='write the generated map here (else a temp dir)')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.process_time()
        path = build(args.keep or Path(tmp) / 'bench_10km.osm')
        t_build = time.process_time() - t0
        from flash_ros.config import GoalConfig
        from flash_ros.map.goals import tables_for
        from flash_ros.map.roadmap import RoadMap

        t0 = time.process_time()
        rm = RoadMap.load(path)
        cold = time.process_time() - t0
        warm = []
        for _ in range(3):
            t0 = time.process_time()
            RoadMap.load(path)
            warm.append(time.process_time() - t0)
        t0 = time.process_time()
        tables_for(rm, GoalConfig())
        t_tables = time.process_time() - t0
        size = path.stat().st_size
    rng = np.random.default_rng(0)
    lane = rng.integers(0, len(rm.lanes), 200)
    s = rng.uniform(0.0, 1.0, 200) * rm.lengths[lane]
    p, h = rm.point_at(lane, s)
    nrm = np.stack([-np.sin(h), np.cos(h)], axis=1)
    p = p + rng.normal(0.0, 0.3, (200, 1)) * nrm
    yaw = h + rng.normal(0.0, 0.05, 200)
    speed = np.full(200, 25.0)
    got = rm.lane_at(p[:, 0], p[:, 1], yaw, speed=speed)
    for _ in range(50):
        rm.lane_at(p[:, 0], p[:, 1], yaw, speed=speed)
    ms = np.empty(args.repeat)
    for i in range(args.repeat):
        t0 = time.process_time()
        rm.lane_at(p[:, 0], p[:, 1], yaw, speed=speed)
        ms[i] = (time.process_time() - t0) * 1e3
    # a point near a lanelet's end may belong to the next one: count the lane or a neighbour along the graph
    ok = np.mean([g == t or g in rm.lanes[t].successors or g in rm.lanes[t].predecessors
                  for g, t in zip(got, lane, strict=True)])
    commit = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    print(f'commit {commit}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, '
          f'load average {os.getloadavg()[0]:.1f} / {os.getloadavg()[1]:.1f} (1 / 5 min), CPU times')
    print(f'map: {len(rm.lanes)} lanelets, {rm.lengths.sum() / 1000:.1f} km of lanes, {size / 1e6:.2f} MB, '
          f'generated in {t_build:.2f} s; lane_at right lane for {100 * ok:.1f} % of the 200 agents')
    print('| load cold s | load warm s (median of 3) | goal tables s | lane_at 200 agents ms (min / median / p90) |')
    print('|---|---|---|---|')
    q = np.percentile(ms, [0, 50, 90])
    print(f'| {cold:.2f} | {np.median(warm):.2f} | {t_tables:.2f} | {q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f} |')


if __name__ == '__main__':
    main()
