"""Agreement of RoadMap.lane_at with the files' Lane_ID (issue 3: >= 98 % of rows per site), and its throughput.

    .venv/bin/python benchmarks/bench_map_lane_agreement.py [FILES...]

Default files: the committed replica samples, the six full replica files in
data/replica when present (simulated), and the real I-80 scene (real NGSIM,
Local_X restored from SMARTS to about 2 ft). Each row is read with
flash_ros.data.ngsim.read_ngsim (vehicle centre, smoothed heading) and its lane from
lane_at is compared with its Lane_ID, once at the vehicle centre (what the
predictor uses) and once at the front centre (the row's own NGSIM position, by
which Lane_ID is defined). Prints a Markdown table.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from flash_ros.data.ngsim import read_ngsim
from flash_ros.map.roadmap import RoadMap

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / 'shared' / 'ngsim'


def site_of(path: Path) -> str:
    name = path.name
    return 'us101' if ('us101' in name or 'am-' in name) else 'i80'


def default_files() -> list[tuple[Path, str]]:
    out = [(SHARED / 'replica' / 'sample-us101-0750am-0752am.txt.gz', 'replica sample (simulated)'),
           (SHARED / 'replica' / 'sample-i80-0400-0401.txt.gz', 'replica sample (simulated)')]
    full = sorted((ROOT / 'data' / 'replica').glob('trajectories-*.txt.gz'))
    out += [(p, 'replica 15 min (simulated)') for p in full]
    out.append((SHARED / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz', 'real NGSIM scene'))
    return out


def main(argv: list[str]) -> None:
    files = [(Path(a), 'given') for a in argv] or default_files()
    maps = {s: RoadMap.for_site(s) for s in ('us101', 'i80')}
    print('| file | data | site | rows | agree (centre) | agree (front centre) | off map '
          '| worst Lane_ID (agree, centre) '
          '| lane_at Mrows/s |')
    print('|---|---|---|---|---|---|---|---|---|')
    for path, what in files:
        site = site_of(path)
        rm = maps[site]
        rows = read_ngsim(path, site=site).rows
        t0 = time.perf_counter()
        got = rm.lane_at(rows['x'], rows['y'], rows['yaw'])
        rate = len(rows) / (time.perf_counter() - t0) / 1e6
        number = np.where(got >= 0, rm.numbers[np.maximum(got, 0)], 0)
        ok = number == rows['lane']
        # the row's own NGSIM position: the front centre, half a length ahead along the heading
        half = 0.5 * rows['length'].astype(np.float64)
        fx, fy = rows['x'] + half * np.cos(rows['yaw']), rows['y'] + half * np.sin(rows['yaw'])
        got_f = rm.lane_at(fx, fy, rows['yaw'])
        ok_f = np.where(got_f >= 0, rm.numbers[np.maximum(got_f, 0)], 0) == rows['lane']
        per = {int(k): ok[rows['lane'] == k].mean() for k in np.unique(rows['lane'])}
        worst = min(per, key=per.get)
        print(f'| {path.name} | {what} | {site} | {len(rows):,} | {100 * ok.mean():.2f} % | {100 * ok_f.mean():.2f} % '
              f'| {100 * (got < 0).mean():.3f} % | {worst} ({100 * per[worst]:.2f} %) | {rate:.2f} |', flush=True)


if __name__ == '__main__':
    main(sys.argv[1:])
