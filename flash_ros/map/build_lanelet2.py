"""Lanelet2 twins of the NGSIM site maps: `config/maps/<site>.osm` from the same site layouts as the .xodr.

Every lane of every lane section of `flash_ros.map.build`'s site spec becomes one lanelet (in traffic
direction, tags `lane_type` = the OpenDRIVE lane type and `ngsim_lane_id`), bounded by lane lines
shared with its neighbours: dashed where the OpenDRIVE map has a broken road mark between two lanes,
solid at the road edges, so the routing graph allows exactly the lane changes the OpenDRIVE
neighbours do. Lanelets that follow each other share their end nodes (a ramp's last or first nodes
are those of the lane it joins or leaves: the direct junctions of the .xodr). Nodes carry
local_x / local_y (the map frame); lat/lon are that frame taken as UTM metres from `SITE_ORIGINS`
(approximate site positions: the NGSIM local frame is straightened, so lat/lon are not a survey).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from flash_ros.map.build import SITE_SPECS, RoadSpec, SiteSpec
from flash_ros.map.lanelet2_map import LaneletBuilder

#: lat/lon of the map frame's (0, 0) written into the .osm (approximate positions of the study areas)
SITE_ORIGINS = {'us101': (34.1405, -118.3640), 'i80': (37.8440, -122.2990)}
#: spacing of the nodes along a lane line whose offset varies (the I-80 merge taper) [m]
TAPER_STEP = 2.0


def _width(lane, s: np.ndarray) -> np.ndarray:
    """Lane width at section-relative s (the OpenDRIVE width polynomials, else the constant width)."""
    if not lane.width_poly:
        return np.full(s.shape, lane.width)
    out = np.zeros(s.shape)
    for k, (so, a, b, c, d) in enumerate(lane.width_poly):
        nxt = lane.width_poly[k + 1][0] if k + 1 < len(lane.width_poly) else np.inf
        m = (s >= so) & (s < nxt) if np.isfinite(nxt) else s >= so
        ds = s[m] - so
        out[m] = a + b * ds + c * ds ** 2 + d * ds ** 3
    return np.maximum(out, 0.0)


def _section_lines(road: RoadSpec, k: int) -> tuple[list[np.ndarray], list]:
    """Lane lines of section k of a straight road, left edge first (n + 1 polylines), and its lanes."""
    sec = road.sections[k]
    s0 = sec.s
    s1 = road.sections[k + 1].s if k + 1 < len(road.sections) else road.length
    lanes = sorted(sec.lanes, key=lambda ln: -ln.odr_id)
    varies = any(ln.width_poly for ln in lanes)
    n = max(int(math.ceil((s1 - s0) / TAPER_STEP)), 1) if varies else 1
    s = s0 + (s1 - s0) * np.arange(n + 1) / n
    u = np.array([math.cos(road.hdg), math.sin(road.hdg)])
    left = np.array([-u[1], u[0]])
    base = np.array([road.x, road.y]) + s[:, None] * u
    lines, d = [], np.zeros(len(s))
    for j in range(len(lanes) + 1):
        if j:
            d = d + _width(lanes[j - 1], s - s0)
        pts = base - d[:, None] * left
        if not varies or not any(ln.width_poly for ln in lanes[:j]):
            pts = pts[[0, -1]]  # a straight line: its two ends
        lines.append(pts)
    return lines, lanes


def to_lanelet2(spec: SiteSpec) -> LaneletBuilder:
    """The site as a Lanelet2 map (lanelet2 API objects), ready to `write`."""
    roads = {r.id: r for r in spec.roads}
    geo: dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray]] = {}  # (road, section, odr id) -> (left, right)
    marks: dict[tuple[str, int, int], tuple[bool, bool]] = {}
    meta = {}
    for road in spec.roads:
        for k in range(len(road.sections)):
            lines, lanes = _section_lines(road, k)
            for j, lane in enumerate(lanes):
                key = (road.id, k, lane.odr_id)
                geo[key] = (lines[j], lines[j + 1])
                inner = j > 0 and lanes[j - 1].mark == 'broken'  # the line left of the lane is lane j-1's mark
                outer = j < len(lanes) - 1 and lane.mark == 'broken'
                marks[key] = (inner, outer)
                meta[key] = lane
    # a ramp joins or leaves a lane through a direct junction: share the nodes where they meet
    for j in spec.junctions:
        for conn in j.connections:
            inc, lnk = roads[conn.incoming], roads[conn.linked]
            for a, b in conn.lane_links:
                ka, kb = (inc.id, len(inc.sections) - 1, a), (lnk.id, 0, b)
                if len(inc.sections[-1].lanes) == 1:  # a one-lane ramp ends where the lane it joins starts
                    la, ra = geo[ka]
                    lb, rb = geo[kb]
                    geo[ka] = (np.vstack([la[:-1], lb[:1]]), np.vstack([ra[:-1], rb[:1]]))
                elif len(lnk.sections[0].lanes) == 1:  # a one-lane ramp starts where the lane it leaves ends
                    la, ra = geo[ka]
                    lb, rb = geo[kb]
                    geo[kb] = (np.vstack([la[-1:], lb[1:]]), np.vstack([ra[-1:], rb[1:]]))
    b = LaneletBuilder(SITE_ORIGINS.get(spec.name, (0.0, 0.0)))
    ways: dict[tuple, object] = {}

    def way(pts: np.ndarray, dashed: bool):
        k = (tuple(np.round(pts, 3).ravel()), dashed)
        if k not in ways:
            ways[k] = b.way(pts, dashed)
        return ways[k]

    for key, (lpts, rpts) in geo.items():
        lane = meta[key]
        inner, outer = marks[key]
        b.lanelet(way(lpts, inner), way(rpts, outer), lane_type=lane.type, ngsim_lane_id=lane.number)
    return b


def build_site_lanelet2(site: str, out_dir: str | Path) -> Path:
    """Write `<out_dir>/<site>.osm` and return its path."""
    if site not in SITE_SPECS:
        raise ValueError(f"unknown site {site!r}: expected one of {sorted(SITE_SPECS)}")
    return to_lanelet2(SITE_SPECS[site]()).write(Path(out_dir) / f'{site}.osm')
