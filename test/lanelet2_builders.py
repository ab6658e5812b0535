"""Lanelet2 twins of the OpenDRIVE test maps of map_builders.py, built with the lanelet2 API (test support):
curve, two-way, LHT, fork and merge.

Each twin is the same road as its OpenDRIVE builder (same reference line, 3.5-m lanes), written as
lanelets: one per lane and road in its direction of travel, lane lines dashed between lanes of one
direction and solid at the road edges and between directions. The geometry is computed here from the
road's plan view (lines and arcs), not read back from the OpenDRIVE file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flash_ros.map.lanelet2_map import LaneletBuilder

WIDTH = 3.5
STEP = 1.0  # node spacing along arcs [m]


def reference(x0: float, y0: float, hdg0: float, geometry: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """Points and headings of a plan view: ('line', length) and ('arc', curvature, angle [rad]) pieces."""
    pts, hdg = [np.array([x0, y0])], [hdg0]
    for g in geometry:
        p, h = pts[-1], hdg[-1]
        if g[0] == 'line':
            n = max(int(np.ceil(g[1] / 50.0)), 1)  # a few nodes on lines (straight either way)
            t = g[1] * np.arange(1, n + 1) / n
            pts += list(p + t[:, None] * np.array([np.cos(h), np.sin(h)]))
            hdg += [h] * n
        else:
            k, angle = g[1], g[2]
            length = abs(angle / k)
            n = max(int(np.ceil(length / STEP)), 2)
            s = length * np.arange(1, n + 1) / n
            hh = h + k * s
            pts += list(p + np.stack([np.sin(hh) - np.sin(h), -np.cos(hh) + np.cos(h)], axis=1) / k)
            hdg += list(hh)
    return np.array(pts), np.array(hdg)


def offset(ref: tuple[np.ndarray, np.ndarray], d: float) -> np.ndarray:
    """The reference line shifted d metres to its left."""
    pts, hdg = ref
    return pts + d * np.stack([-np.sin(hdg), np.cos(hdg)], axis=1)


def _lines(b: LaneletBuilder, ref, offsets: list[float], dashed: list[bool]) -> list:
    return [b.way(offset(ref, d), dash) for d, dash in zip(offsets, dashed, strict=True)]


def _one_way(b: LaneletBuilder, ref, lanes: int, d0: float = 0.0) -> list:
    """`lanes` lanelets right of the reference line (from d0 outward), along it; returns them left to right."""
    lines = _lines(b, ref, [d0 - WIDTH * j for j in range(lanes + 1)], [0 < j < lanes for j in range(lanes + 1)])
    return [b.lanelet(lines[j], lines[j + 1]) for j in range(lanes)]


def curve(folder: Path, radius: float = 300.0, angle_deg: float = 60.0, lanes: int = 3) -> Path:
    b = LaneletBuilder()
    ref = reference(0.0, 0.0, 0.0, [('line', 100.0), ('arc', 1.0 / radius, np.radians(angle_deg)),
                                    ('line', 100.0)])
    _one_way(b, ref, lanes)
    return b.write(Path(folder) / f'curve_{radius:.0f}.osm')


def two_way(folder: Path, lanes: int = 2, rule: str = 'RHT', name: str = 'two_way') -> Path:
    """2 x `lanes` lanes on a 150 m straight then a 400 m, 30 deg arc; RHT: lanes right of the reference
    line run along it, LHT: lanes left of it do. The centre line between the directions is solid."""
    b = LaneletBuilder()
    ref = reference(0.0, 0.0, 0.0, [('line', 150.0), ('arc', 1.0 / 400.0, np.radians(30.0))])
    offsets = [WIDTH * j for j in range(lanes, -lanes - 1, -1)]  # left edge ... right edge
    dashed = [0 < abs(j) < lanes for j in range(lanes, -lanes - 1, -1)]
    lines = dict(zip(offsets, _lines(b, ref, offsets, dashed), strict=True))
    for j in range(lanes):
        inner, outer = WIDTH * j, WIDTH * (j + 1)
        if rule == 'RHT':  # right side along (left bound nearer the centre), left side against
            b.lanelet(lines[-inner], lines[-outer])
            b.lanelet(lines[inner].invert(), lines[outer].invert())
        else:
            b.lanelet(lines[outer], lines[inner])
            b.lanelet(lines[-outer].invert(), lines[-inner].invert())
    return b.write(Path(folder) / f'{name}.osm')


def lht(folder: Path) -> Path:
    return two_way(folder, rule='LHT', name='lht')


def fork(folder: Path) -> Path:
    """Road 1 (3 lanes, 200 m); at its end 3 lanelets straight on (40 m, then road 2, 200 m) and, from the
    right lane, a ramp lanelet curving right (radius 150 m, 15 deg) into road 3 (15 deg more, then 150 m)."""
    b = LaneletBuilder()
    _one_way(b, reference(0.0, 0.0, 0.0, [('line', 200.0)]), 3)
    _one_way(b, reference(200.0, 0.0, 0.0, [('line', 40.0)]), 3)
    _one_way(b, reference(240.0, 0.0, 0.0, [('line', 200.0)]), 3)
    ramp = reference(200.0, -2 * WIDTH, 0.0, [('arc', -1.0 / 150.0, np.radians(15.0))])
    _one_way(b, ramp, 1)
    _one_way(b, reference(*ramp[0][-1], ramp[1][-1], [('arc', -1.0 / 150.0, np.radians(15.0)), ('line', 150.0)]), 1)
    return b.write(Path(folder) / 'fork.osm')


def merge(folder: Path) -> Path:
    """Road 1 (3 lanes, 200 m), 40 m straight on, road 2 (300 m); a 1-lane ramp (150 m straight at 15 deg,
    then an arc of radius 150 m turning right by 15 deg) ends where road 2's right lane starts."""
    b = LaneletBuilder()
    _one_way(b, reference(0.0, 0.0, 0.0, [('line', 200.0)]), 3)
    _one_way(b, reference(200.0, 0.0, 0.0, [('line', 40.0)]), 3)
    _one_way(b, reference(240.0, 0.0, 0.0, [('line', 300.0)]), 3)
    k, h0 = -1.0 / 150.0, np.radians(15.0)
    arc0 = np.array([240.0 - (0.0 - np.sin(h0)) / k, -2 * WIDTH - (-1.0 + np.cos(h0)) / k])  # the arc ends at (240, -7)
    line0 = arc0 - 150.0 * np.array([np.cos(h0), np.sin(h0)])
    _one_way(b, reference(*line0, h0, [('line', 150.0)]), 1)
    _one_way(b, reference(*arc0, h0, [('arc', k, h0)]), 1)
    return b.write(Path(folder) / 'merge.osm')


#: OpenDRIVE builder name -> its Lanelet2 twin
TWINS = {'curve': curve, 'two_way': two_way, 'lht': lht, 'fork': fork, 'merge': merge}
