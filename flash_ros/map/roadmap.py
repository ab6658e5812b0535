"""Lane-level map API over an OpenDRIVE file: lanes, their graph, lane-at-pose and Frenet queries.

Geometry is read with pyxodr (lane centre lines and boundaries sampled along the
reference line). pyxodr 0.1.3 links lanes only road-to-road, not through
junctions, so the lane graph (successors through plain links *and* direct or
common junctions, neighbours inside a lane section) is resolved here from the
same XML tree. Everything the per-frame queries need is precomputed at load as flat numpy
tables: each lane's centre line is simplified to the fewest straight segments
that stay within 1 cm (width 3 cm) of pyxodr's samples (the NGSIM maps are
straight, so most lanes are one segment), and a 20-m grid lists the segments
near each cell, so `lane_at` looks at about a dozen candidates per point
(about 0.3 ms for a frame of 200 agents, see docs/BENCHMARKS.md).

Every drivable lane becomes a `Lane`, oriented along its traffic (the road's
`rule`, right-hand traffic by default; connecting roads as their junction enters
them); non-drivable lanes are ignored and `RoadMap.skipped` says which. Geometry
is held in the map's local frame (`RoadMap.origin` subtracted, float64).
"""

from __future__ import annotations

import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flash_ros.jit import clip, maximum, njit

#: OpenDRIVE lane types a vehicle may drive in.
DRIVABLE_TYPES = frozenset({'driving', 'entry', 'exit', 'onRamp', 'offRamp', 'connectingRamp', 'HOV', 'bus', 'taxi',
                            'bidirectional'})
#: Lane types that are part of the main carriageway (the rest are ramps or auxiliary lanes).
MAINLINE_TYPES = frozenset({'driving', 'HOV', 'bus', 'taxi'})

SITES = ('us101', 'i80')
#: map file suffixes RoadMap.load reads, and their formats
MAP_SUFFIXES = {'.xodr': 'OpenDRIVE', '.osm': 'Lanelet2'}
#: lane_at looks only at segments near the point: cell size of that index [m], and how far outside a lane's
#: edge a segment is still a candidate [m] (the largest usable `margin`).
GRID_CELL = 20.0
GRID_PAD = 2.0
_SITE_CACHE: dict[tuple[str, int], RoadMap] = {}
#: origin='auto' keeps (0, 0) for maps within this distance of their frame's origin [m] (float32 there
#: resolves 1 mm); farther maps get their centre as the local origin.
AUTO_ORIGIN_RADIUS = 10_000.0
#: lane_at: a vehicle moving at least this fast [m/s] is never put on a lane whose direction differs from
#: its heading by more than `max_heading`; slower ones (noisy heading) may fall back to position only.
HEADING_GATE_SPEED = 2.0


class MapError(ValueError):
    """The map file cannot be used: what is wrong and where (file; road and lane, or lanelet, way or node)."""


@dataclass
class Lane:
    """One lane of one lane section, in the direction of travel.

    `centre`, `s`, `width` are the simplified centre polyline (vertices where the
    direction or the width changes), its arc length from the lane start and the
    lane width at each vertex; widths are linear between vertices.
    """

    index: int
    road: str
    section: int
    odr_id: int
    type: str
    number: int  # NGSIM Lane_ID this lane models
    centre: np.ndarray  # (N, 2) float64, map frame
    s: np.ndarray  # (N,)
    width: np.ndarray  # (N,)
    left: int = -1  # drivable neighbour lane index on the left, same direction, -1 if none
    right: int = -1
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    along: bool = True  # traffic runs along the road's reference line (centre is stored in traffic order)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def mainline(self) -> bool:
        """True for lanes of the main carriageway (not a ramp, acceleration or auxiliary lane)."""
        return self.type in MAINLINE_TYPES

    def __repr__(self) -> str:
        return (f'Lane({self.index}: road {self.road} sec {self.section} id {self.odr_id} {self.type} '
                f'NGSIM {self.number}, {self.length:.1f} m, L {self.left} R {self.right}, '
                f'succ {self.successors}, pred {self.predecessors})')


def _simplify(points: np.ndarray, width: np.ndarray, tol: float = 0.01, wtol: float = 0.03) -> np.ndarray:
    """Vertices kept by Douglas-Peucker: position within `tol` and width within `wtol` of the samples [m]."""
    n = len(points)
    if n <= 2:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, b = points[i], points[j]
        ab = b - a
        seg = float(np.hypot(*ab))
        mid = points[i + 1:j]
        if seg < 1e-12:
            dist = np.hypot(*(mid - a).T)
        else:
            dist = np.abs(ab[0] * (mid[:, 1] - a[1]) - ab[1] * (mid[:, 0] - a[0])) / seg
        # width error against linear interpolation along the chord
        frac = np.clip(((mid - a) @ ab) / max(seg * seg, 1e-12), 0.0, 1.0)
        werr = np.abs(width[i + 1:j] - (width[i] + frac * (width[j] - width[i])))
        err = np.maximum(dist / tol, werr / wtol)
        k = int(np.argmax(err))
        if err[k] > 1.0:
            m = i + 1 + k
            keep[m] = True
            stack.extend([(i, m), (m, j)])
    return np.flatnonzero(keep)


@njit(inline='always')
def _cell(px, py, g0x, g0y, gnx, gny, n_cells):
    """Grid cell of a point; the last (sentinel) row outside the grid or for a NaN point."""
    cx = np.floor((px - g0x) / GRID_CELL)
    cy = np.floor((py - g0y) / GRID_CELL)
    if cx >= 0 and cx < gnx and cy >= 0 and cy < gny:
        return int(cy * gnx + cx)
    return n_cells - 1


@njit(inline='always')
def _rank(px, py, pyaw, g, max_heading):
    """(rank, heading misfit) of a point against one packed segment g: inside the lane, |d| / half width - 1
    in [-1, 0]; outside, the distance to the lane's edge or end (> 0). A NaN yaw fits every heading."""
    rx = px - g[0]
    ry = py - g[1]
    ux, uy = g[2], g[3]
    along = rx * ux + ry * uy  # metres along the segment
    d = ux * ry - uy * rx  # left positive
    seg_len = g[4]
    t = clip(along / seg_len, 0.0, 1.0)
    half = maximum(0.5 * (g[5] + t * g[6]), 1e-3)
    # distance beyond the segment ends; interior joints are covered by the next segment
    excess = maximum(-along, 0.0) + maximum(along - seg_len, 0.0)
    ad = abs(d)
    if excess <= 0.0 and ad <= half:
        rank = ad / half - 1.0
    else:
        rank = maximum(ad - half, 0.0) + excess
    bad = abs((pyaw - g[7] + np.pi) % (2.0 * np.pi) - np.pi) > max_heading
    return rank, bad


@njit(inline='always')
def _first_min(best, k, value, c):
    """np.argmin's choice while scanning: the first minimum, or the first NaN."""
    if best != best:
        return best, k
    if value != value or value < best:
        return value, c
    return best, k


@njit
def _lane_at_kernel(g0x, g0y, gnx, gny, cand, gpack, glane, x, y, yaw, loose, margin, max_heading, out):
    """`RoadMap.lane_at` for every point (see its docstring): best fitting candidate, else (loose) the nearest."""
    n_cells, width = cand.shape
    for i in range(x.size):
        cell = _cell(x[i], y[i], g0x, g0y, gnx, gny, n_cells)
        best, k, best_any, k_any = np.inf, 0, np.inf, 0
        for c in range(width):
            rank, bad = _rank(x[i], y[i], yaw[i], gpack[cand[cell, c]], max_heading)
            ranked = np.inf if bad else rank
            if c == 0:
                best, best_any = ranked, rank
            else:
                best, k = _first_min(best, k, ranked, c)
                best_any, k_any = _first_min(best_any, k_any, rank, c)
        if loose[i] and not best <= margin:
            k, best = k_any, best_any
        lane = glane[cand[cell, k]]
        out[i] = lane if (np.isfinite(best) and best <= margin) else -1


@njit
def _lanes_at_kernel(g0x, g0y, gnx, gny, cand, gpack, glane, x, y, yaw, margin, max_heading, out):
    """`RoadMap.lanes_at`: every candidate lane within `margin` whose heading fits (last column: the sentinel)."""
    n_cells, width = cand.shape
    for i in range(x.size):
        cell = _cell(x[i], y[i], g0x, g0y, gnx, gny, n_cells)
        for c in range(width):
            seg = cand[cell, c]
            rank, bad = _rank(x[i], y[i], yaw[i], gpack[seg], max_heading)
            if rank <= margin and not bad:
                out[i, glane[seg]] = True


@njit
def _frenet_kernel(lane, x, y, seg_table, n_segs, a, u, seg_len, s0, first, last, s_out, d_out):
    """`RoadMap.frenet` of each point: a lane of one segment directly; on a polyline the nearest segment (first
    minimum of the squared distance to the segment, as argmin: a NaN wins), extrapolating only the first and
    last segments."""
    inf = np.inf
    for i in range(x.size):
        ln = lane[i]
        if n_segs[ln] <= 1:  # a straight lane (nearly all of them): no search over segments
            g = seg_table[ln, 0]
            rx, ry = x[i] - a[g, 0], y[i] - a[g, 1]
            ux, uy = u[g, 0], u[g, 1]
            s_out[i] = rx * ux + ry * uy
            d_out[i] = ux * ry - uy * rx
            continue
        k_best, best, a_best, d_best = -1, inf, 0.0, 0.0
        for c in range(seg_table.shape[1]):
            g = seg_table[ln, c]
            if g < 0:
                dist2 = inf
                along = d = 0.0
            else:
                rx, ry = x[i] - a[g, 0], y[i] - a[g, 1]
                ux, uy = u[g, 0], u[g, 1]
                along = rx * ux + ry * uy
                d = ux * ry - uy * rx
                e = along - clip(along, 0.0, seg_len[g])
                dist2 = e * e + d * d
            if k_best < 0 or dist2 < best or dist2 != dist2:
                k_best, best, a_best, d_best = c, dist2, along, d
                if dist2 != dist2:
                    break
        g = seg_table[ln, k_best]
        lo = -inf if first[g] else 0.0
        hi = inf if last[g] else seg_len[g]
        s_out[i] = s0[g] + clip(a_best, lo, hi)
        d_out[i] = d_best


def warm_kernels() -> None:
    """Compile (or load from the cache) the Frenet kernel on a one-lane, two-segment table."""
    table = np.array([[0, 1]], np.int64)
    pts = np.array([[0.0, 0.0], [1.0, 0.0]])
    one, z, flag = np.ones(2), np.zeros(2), np.ones(2, bool)
    _frenet_kernel(np.zeros(2, np.int64), z, z, table, np.array([2], np.int64), pts, pts[::-1].copy(), one, one,
                   flag, flag, np.empty(2), np.empty(2))


class RoadMap:
    """Lanes of an OpenDRIVE or Lanelet2 map with vectorised pose queries. Build with `load` or `for_site`."""

    def __init__(self, lanes: list[Lane], source: str = '<memory>', skipped: list[str] | None = None, *,
                 origin: tuple[float, float] = (0.0, 0.0)):
        if not lanes:
            raise MapError(f'{source}: the map has no drivable lane')
        self.lanes = lanes
        self.source = source
        self.skipped = skipped or []
        #: map-frame position of the local frame's (0, 0): lanes and all queries are in the local frame
        self.origin = np.array(origin, dtype=np.float64)
        self._build_tables()

    def to_local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame coordinates (float64) to the local frame of every query."""
        return np.asarray(x, np.float64) - self.origin[0], np.asarray(y, np.float64) - self.origin[1]

    def to_map(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Local-frame coordinates back to the map frame."""
        return np.asarray(x, np.float64) + self.origin[0], np.asarray(y, np.float64) + self.origin[1]

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path, resolution: float = 0.1, *, origin: str | tuple[float, float] = 'auto',
             projector: str = 'Local', origin_lat: float = 0.0, origin_lon: float = 0.0) -> RoadMap:
        """Read a map by its suffix: `.xodr` OpenDRIVE, `.osm` Lanelet2.

        OpenDRIVE: pyxodr geometry sampled every `resolution` m, lane graph from the XML. Lanelet2
        (flash_ros.map.lanelet2_map): lanelets and the lanelet2 routing graph; nodes at their
        local_x / local_y, else lat/lon projected with `projector` ('Local', 'LocalCartesianUTM' /
        'UTM', 'LocalCartesian') at (`origin_lat`, `origin_lon`).

        `origin` is the map-frame point that becomes (0, 0) of the map's local frame, where all geometry
        is held and every query works (float64): 'auto' (the centre of the map's extent, rounded to
        100 m, when the map lies farther than `AUTO_ORIGIN_RADIUS` from its frame's origin, else (0, 0)),
        or (x, y). Callers convert with `to_local` / `to_map`.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in MAP_SUFFIXES:
            raise MapError(f"{path}: unknown map format {path.suffix!r}: expected .xodr (OpenDRIVE) or .osm (Lanelet2)")
        if not path.is_file():
            raise MapError(f'{path}: {MAP_SUFFIXES[suffix]} file not found')
        if suffix == '.osm':
            from flash_ros.map.lanelet2_map import read_lanelet2

            lanes, skipped = read_lanelet2(path, projector=projector, origin_lat=origin_lat, origin_lon=origin_lon,
                                           error=MapError)
        else:
            lanes, skipped = _read_opendrive(path, resolution)
        centre = _auto_origin(lanes) if isinstance(origin, str) and origin == 'auto' else origin
        try:
            ox, oy = (float(v) for v in centre)
        except (TypeError, ValueError) as exc:
            raise MapError(f"{path}: origin must be 'auto' or (x, y), got {origin!r}") from exc
        if not (np.isfinite(ox) and np.isfinite(oy)):
            raise MapError(f'{path}: origin must be finite, got {origin!r}')
        for lane in lanes:
            lane.centre = lane.centre - np.array([ox, oy])
        return cls(lanes, str(path), skipped, origin=(ox, oy))

    @classmethod
    def for_site(cls, site: str) -> RoadMap:
        """The bundled map of an NGSIM site ('us101' or 'i80'), installed or in the source tree.

        Loaded once per process and file version and shared (maps are read-only; loading
        takes about a second); use `load` for a private copy.
        """
        path = site_map_path(site)
        key = (str(path), path.stat().st_mtime_ns)
        if key not in _SITE_CACHE:
            _SITE_CACHE[key] = cls.load(path, origin=(0.0, 0.0))  # the NGSIM maps are local already
        return _SITE_CACHE[key]

    # ------------------------------------------------------------------ tables
    def _build_tables(self) -> None:
        a, b, lane_of, s0, w0, w1, first, last = [], [], [], [], [], [], [], []
        for lane in self.lanes:
            n = len(lane.centre) - 1
            if n < 1:
                raise MapError(f'{self.source}: lane {lane.index} (road {lane.road} id {lane.odr_id}) has one point')
            a.append(lane.centre[:-1])
            b.append(lane.centre[1:])
            lane_of.append(np.full(n, lane.index))
            s0.append(lane.s[:-1])
            w0.append(lane.width[:-1])
            w1.append(lane.width[1:])
            f = np.zeros(n, bool)
            f[0] = True
            la = np.zeros(n, bool)
            la[-1] = True
            first.append(f)
            last.append(la)
        self._a = np.concatenate(a)
        d = np.concatenate(b) - self._a
        self._len = np.hypot(d[:, 0], d[:, 1])
        self._u = d / self._len[:, None]
        self._lane_of = np.concatenate(lane_of).astype(np.int64)
        self._s0 = np.concatenate(s0)
        self._w0 = np.concatenate(w0)
        self._dw = np.concatenate(w1) - self._w0
        self._first = np.concatenate(first)
        self._last = np.concatenate(last)
        self._hdg = np.arctan2(self._u[:, 1], self._u[:, 0])
        counts = np.bincount(self._lane_of, minlength=len(self.lanes))
        kmax = int(counts.max())
        start = np.r_[0, np.cumsum(counts)[:-1]]
        self._n_segs = counts.astype(np.int64)
        self._seg_table = np.full((len(self.lanes), kmax), -1, dtype=np.int64)
        for i, (st, c) in enumerate(zip(start, counts, strict=True)):
            self._seg_table[i, :c] = np.arange(st, st + c)
        self.numbers = np.array([ln.number for ln in self.lanes], dtype=np.int64)
        self.lengths = np.array([ln.length for ln in self.lanes])
        self.left = np.array([ln.left for ln in self.lanes], dtype=np.int64)
        self.right = np.array([ln.right for ln in self.lanes], dtype=np.int64)
        allxy = np.concatenate([ln.centre for ln in self.lanes])
        self.bounds = (allxy.min(axis=0) - 10.0, allxy.max(axis=0) + 10.0)
        self._build_grid()

    # ------------------------------------------------------------------ queries
    def lane_at(self, x, y, yaw=None, *, speed=None, margin: float = 0.6, max_heading: float = np.pi / 2,
                strict_heading: bool = False) -> np.ndarray:
        """Best lane index at each pose, -1 off the map, vectorised over agents.

        A lane fits a point when the point projects inside it (|d| <= width/2) and
        the heading differs from the lane's by less than `max_heading` (90 deg: on a
        two-way road the oncoming carriageway differs by 180 deg); among fitting
        lanes the one whose centre is nearest (relative to its half width) wins.
        Points up to `margin` metres outside every lane still get the nearest lane
        (noise and half-out vehicles at the road edge). `yaw` may be None or NaN
        (no heading check). When no lane passes the heading check, the
        position-only best lane is returned for agents slower than
        `HEADING_GATE_SPEED` (the heading of a nearly stopped vehicle, derived
        from noisy positions, can point anywhere), and for every agent when
        `speed` is None (callers without speeds, on one-way maps); never with
        `strict_heading`. A moving vehicle whose heading fits no lane is off the
        map (-1), not on the wrong carriageway.
        """
        if not 0.0 <= margin <= GRID_PAD:
            raise ValueError(f'lane_at: margin must be in [0, {GRID_PAD}] m, got {margin}')
        x = np.atleast_1d(np.asarray(x, dtype=np.float64))
        y = np.atleast_1d(np.asarray(y, dtype=np.float64))
        if yaw is None:
            yaw = np.full(x.shape, np.nan)
        yaw = np.broadcast_to(np.atleast_1d(np.asarray(yaw, dtype=np.float64)), x.shape)
        if x.shape != y.shape:
            raise ValueError(f'lane_at: x {x.shape} and y {y.shape} differ in shape')
        if strict_heading:
            loose = np.zeros(x.shape, bool)
        elif speed is None:
            loose = np.ones(x.shape, bool)
        else:
            sp = np.broadcast_to(np.atleast_1d(np.asarray(speed, dtype=np.float64)), x.shape)
            loose = ~(sp >= HEADING_GATE_SPEED)  # NaN speed: unknown, allowed
        out = np.empty(x.shape, dtype=np.int64)
        _lane_at_kernel(*self._grid_args(), np.ascontiguousarray(x.ravel()), np.ascontiguousarray(y.ravel()),
                        np.ascontiguousarray(yaw.ravel()), np.ascontiguousarray(loose.ravel()), float(margin),
                        float(max_heading), out.reshape(-1))
        return out

    def lanes_at(self, x, y, yaw=None, *, margin: float = 0.0, max_heading: float = np.pi / 2) -> np.ndarray:
        """Every lane at each pose: bool (M, n_lanes), True where the point is inside the lane (or within
        `margin` m of it) and the heading fits (a NaN / None yaw fits every lane). Overlaps happen where
        lanes meet (lane-section and junction boundaries)."""
        if not 0.0 <= margin <= GRID_PAD:
            raise ValueError(f'lanes_at: margin must be in [0, {GRID_PAD}] m, got {margin}')
        x = np.atleast_1d(np.asarray(x, dtype=np.float64)).ravel()
        y = np.atleast_1d(np.asarray(y, dtype=np.float64)).ravel()
        yaw = np.full(x.shape, np.nan) if yaw is None else \
            np.broadcast_to(np.atleast_1d(np.asarray(yaw, dtype=np.float64)).ravel(), x.shape)
        out = np.zeros((len(x), len(self.lanes) + 1), dtype=bool)  # last column: the grid's sentinel
        _lanes_at_kernel(*self._grid_args(), np.ascontiguousarray(x), np.ascontiguousarray(y),
                         np.ascontiguousarray(yaw), float(margin), float(max_heading), out)
        return out[:, :-1]

    def _build_grid(self) -> None:
        """Candidate segments per GRID_CELL-metre cell: those whose lane area (+ GRID_PAD) touches the cell."""
        ends = self._a + self._len[:, None] * self._u
        reach = 0.5 * np.maximum(self._w0, self._w0 + self._dw) + GRID_PAD
        lo = np.minimum(self._a, ends) - reach[:, None]
        hi = np.maximum(self._a, ends) + reach[:, None]
        self._g0 = lo.min(axis=0)
        self._gn = np.floor((hi.max(axis=0) - self._g0) / GRID_CELL).astype(np.int64) + 1
        c_lo = np.floor((lo - self._g0) / GRID_CELL).astype(np.int64)
        c_hi = np.floor((hi - self._g0) / GRID_CELL).astype(np.int64)
        cells: list[list[int]] = [[] for _ in range(int(self._gn[0] * self._gn[1]))]
        for k in range(len(self._a)):
            for cy in range(c_lo[k, 1], c_hi[k, 1] + 1):
                for cx in range(c_lo[k, 0], c_hi[k, 0] + 1):
                    cells[cy * self._gn[0] + cx].append(k)
        width = max(1, max(len(c) for c in cells))
        sentinel = len(self._a)  # a segment far away: never fits, so padding needs no mask
        cand = np.full((len(cells) + 1, width), sentinel, dtype=np.int64)  # last row: outside the grid
        for i, c in enumerate(cells):
            cand[i, :len(c)] = c
        self._cand = cand
        fields = np.column_stack([self._a, self._u, self._len, self._w0, self._dw, self._hdg])
        self._gpack = np.concatenate([fields, [[1e12, 1e12, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0]]])
        self._glane = np.r_[self._lane_of, -1]

    def _grid_args(self) -> tuple:
        """The candidate grid as the kernels take it: origin, size, candidate rows, packed segments, lanes."""
        return (float(self._g0[0]), float(self._g0[1]), int(self._gn[0]), int(self._gn[1]), self._cand,
                self._gpack, self._glane)

    def frenet(self, lane, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of points relative to `lane` (an index or an array of one index per point).

        s is the arc length from the lane start (extrapolated along the first/last
        segment before the start / after the end, so it can be < 0 or > length),
        d the signed lateral offset from the centre line, positive to the left.
        """
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        lane = np.asarray(lane, dtype=np.int64)
        shape = x.shape
        if not x.shape == y.shape == lane.shape:
            shape = np.broadcast_shapes(x.shape, y.shape, lane.shape)
            x, y, lane = (np.broadcast_to(v, shape) for v in (x, y, lane))
        x, y, lane = x.ravel(), y.ravel(), lane.ravel()  # contiguous
        if lane.size and (lane.min() < 0 or lane.max() >= len(self.lanes)):
            raise IndexError(f'frenet: lane index out of range [0, {len(self.lanes)}): {lane.min()}..{lane.max()}')
        s, d = np.empty(lane.size), np.empty(lane.size)
        _frenet_kernel(lane, x, y, self._seg_table, self._n_segs, self._a, self._u, self._len, self._s0, self._first,
                       self._last, s, d)
        return s.reshape(shape), d.reshape(shape)

    def _segment_at(self, lane, s) -> tuple[tuple, np.ndarray, np.ndarray]:
        """Broadcast (lane, s), flatten them, and find the segment of each lane holding each s."""
        lane = np.asarray(lane, dtype=np.int64)
        s = np.asarray(s, dtype=np.float64)
        shape = np.broadcast_shapes(lane.shape, s.shape)
        lane, s = (np.broadcast_to(v, shape).ravel() for v in (lane, s))
        segs = self._seg_table[lane]
        s0 = np.where(segs >= 0, self._s0[np.maximum(segs, 0)], np.inf)
        k = np.maximum((s0 <= s[:, None]).sum(axis=1) - 1, 0)
        return shape, s, segs[np.arange(len(s)), k]

    def point_at(self, lane, s) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line point (M, 2) and heading (M,) of `lane` at arc length s (extrapolated past the ends)."""
        shape, s, seg = self._segment_at(lane, s)
        local = s - self._s0[seg]
        p = self._a[seg] + local[:, None] * self._u[seg]
        return p.reshape(shape + (2,)), self._hdg[seg].reshape(shape)

    def width_at(self, lane, s) -> np.ndarray:
        """Lane width at arc length s (clamped to the lane's ends)."""
        shape, s, seg = self._segment_at(lane, s)
        t = np.clip((s - self._s0[seg]) / self._len[seg], 0.0, 1.0)
        return (self._w0[seg] + t * self._dw[seg]).reshape(shape)

    def centreline(self, lane: int, offset: float = 0.0, spacing: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Points every `spacing` m along the lane (and its end), shifted `offset` m to the left: (xy (N,2), s (N,))."""
        lane = int(lane)
        if not 0 <= lane < len(self.lanes):
            raise IndexError(f'centreline: lane {lane} out of range [0, {len(self.lanes)})')
        if spacing <= 0:
            raise ValueError(f'centreline: spacing must be > 0, got {spacing}')
        length = self.lanes[lane].length
        s = np.append(np.arange(0.0, length, spacing), length)
        p, h = self.point_at(np.full(s.shape, lane), s)
        if offset:
            p = p + offset * np.stack([-np.sin(h), np.cos(h)], axis=1)
        return p, s

    def lane_by_number(self, number: int) -> list[int]:
        """Indices of all lanes that model NGSIM Lane_ID `number`, upstream first."""
        return [ln.index for ln in self.lanes if ln.number == number]


# ---------------------------------------------------------------------- XML graph
def _read_opendrive(path: Path, resolution: float) -> tuple[list[Lane], list[str]]:
    """Lanes (map frame) and skipped lanes of an OpenDRIVE file."""
    from pyxodr.road_objects.network import RoadNetwork

    with _readable_copy(path) as readable:
        try:
            network = RoadNetwork(str(readable), resolution=resolution)
            roads = network.get_roads()
        except Exception as exc:  # lxml / pyxodr errors: say which file
            raise MapError(f'{path}: cannot read OpenDRIVE: {exc}') from exc
        return _lanes_from_network(network, roads, str(path))


def _auto_origin(lanes: list[Lane]) -> tuple[float, float]:
    """The 'auto' origin: the extent's centre rounded to 100 m, or (0, 0) for a map near its frame's origin."""
    xy = np.concatenate([ln.centre for ln in lanes])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    if max(np.abs(lo).max(), np.abs(hi).max()) <= AUTO_ORIGIN_RADIUS:
        return 0.0, 0.0
    c = np.round(0.5 * (lo + hi) / 100.0) * 100.0
    return float(c[0]), float(c[1])


@contextmanager
def _readable_copy(path: Path):
    """`path`, or a temporary copy with the geometries pyxodr cannot evaluate rewritten exactly.

    pyxodr 0.1.3 divides by the curvature's rate of change, so a `<spiral>` whose curvStart equals its
    curvEnd (a constant-curvature spiral, legal OpenDRIVE, used by exporters) raises. Such a spiral is an
    arc (or a line at zero curvature): the copy says so. Nothing else is changed.
    """
    from lxml import etree

    try:
        tree = etree.parse(str(path))
    except Exception as exc:
        raise MapError(f'{path}: not readable XML: {exc}') from exc
    changed = 0
    root = tree.getroot()
    ids = {'road': {r.attrib.get('id') for r in root.iter('road')},
           'junction': {j.attrib.get('id') for j in root.iter('junction')}}
    for road in root.iter('road'):
        rl = road.find('link')
        for end in (rl if rl is not None else []):
            kind, eid = end.attrib.get('elementType'), end.attrib.get('elementId')
            if kind in ids and eid not in ids[kind]:
                raise MapError(f"{path}: road {road.attrib.get('id')} {end.tag} link names missing {kind} {eid}")
        rule = road.attrib.get('rule', 'RHT')
        if rule not in ('RHT', 'LHT'):
            raise MapError(f"{path}: road {road.attrib.get('id')}: rule {rule!r} is neither 'RHT' nor 'LHT'")
        for geo in road.iter('geometry'):
            sp = geo.find('spiral')
            if sp is None:
                continue
            try:
                c0, c1 = float(sp.attrib['curvStart']), float(sp.attrib['curvEnd'])
            except (KeyError, ValueError) as exc:
                raise MapError(f"{path}: road {road.attrib.get('id')} geometry at s={geo.attrib.get('s')}: "
                               f'spiral without a numeric curvStart / curvEnd') from exc
            if abs(c1 - c0) <= 1e-12:
                geo.remove(sp)
                etree.SubElement(geo, 'line') if c0 == 0.0 else etree.SubElement(geo, 'arc', curvature=repr(c0))
                changed += 1
    if not changed:
        yield path
        return
    with tempfile.TemporaryDirectory(prefix='flash_ros_map_') as tmp:
        out = Path(tmp) / path.name
        tree.write(str(out))
        yield out


def _user_number(lane_xml) -> int | None:
    for ud in lane_xml.findall('userData'):
        if ud.attrib.get('code') == 'ngsim_lane_id':
            return int(ud.attrib['value'])
    return None


def _enters_junction(road, lane_id: int, junction_id: str) -> bool:
    """Whether traffic of lane `lane_id` of a (non-junction) road flows into junction `junction_id`."""
    along = (lane_id < 0) == (road.road_xml.attrib.get('rule', 'RHT') == 'RHT')
    rl = road.road_xml.find('link')
    end = rl.find('successor' if along else 'predecessor') if rl is not None else None
    return (end is not None and end.attrib.get('elementType') == 'junction'
            and end.attrib.get('elementId') == junction_id)


def _direction_overrides(junctions: dict, road_by_id: dict) -> dict[tuple[str, int], bool]:
    """(connecting road, lane id) -> driven along its reference line, from the junctions' contact points.

    A connecting road entered at its end is driven against its reference line whatever its rule says.
    Only connections whose incoming lane's traffic flows into the junction count (junctions often list
    the same connecting road for both of its ends).
    """
    out: dict[tuple[str, int], bool] = {}
    for jid, j in junctions.items():
        for conn in j.findall('connection'):
            road = conn.attrib.get('connectingRoad') or conn.attrib.get('linkedRoad')
            incoming = road_by_id.get(conn.attrib.get('incomingRoad'))
            along = conn.attrib.get('contactPoint', 'start') == 'start'
            for ll in conn.findall('laneLink'):
                if incoming is None or _enters_junction(incoming, int(ll.attrib['from']), jid):
                    out[(str(road), int(ll.attrib['to']))] = along
    return out


def _lanes_from_network(network, roads, source: str) -> tuple[list[Lane], list[str]]:
    """Lanes, neighbours and successors of a pyxodr network (junction links resolved from its XML).

    Every drivable lane is loaded and oriented along its traffic: lanes right of the reference line
    (negative ids) run along it on right-hand-traffic roads (`rule` RHT, the default), lanes left of it
    on LHT roads; a connecting road runs the way its junction enters it. Successors follow traffic.
    """
    lanes: list[Lane] = []
    key_to_index: dict[tuple[str, int, int], int] = {}
    skipped: list[str] = []
    road_by_id = {str(r.id): r for r in roads}
    junctions = {j.attrib['id']: j for j in network.root.findall('junction')}
    overrides = _direction_overrides(junctions, road_by_id)
    for road in roads:
        try:
            _load_road(road, lanes, key_to_index, skipped, overrides, source)
        except MapError:
            raise
        except Exception as exc:  # a pyxodr failure inside one road: name it and its geometries
            kinds = [next((c.tag for c in g), '?') for g in road.road_xml.iter('geometry')]
            raise MapError(f"{source}: road {road.id}: cannot evaluate its geometry ({', '.join(kinds)}): "
                           f'{type(exc).__name__}: {exc}') from exc
    _link_lanes(lanes, key_to_index, road_by_id, junctions, source)
    return lanes, skipped


def _load_road(road, lanes, key_to_index, skipped, overrides, source) -> None:
    """Append the drivable lanes of one road, oriented along their traffic."""
    rule = road.road_xml.attrib.get('rule', 'RHT')
    if rule not in ('RHT', 'LHT'):
        raise MapError(f"{source}: road {road.id}: rule {rule!r} is neither 'RHT' nor 'LHT'")
    in_junction = road.road_xml.attrib.get('junction', '-1') not in ('-1', '')
    for sec_i, section in enumerate(road.lane_sections):
        for pl in section.lanes:
            where = f'{source}: road {road.id} section {sec_i} lane {pl.id}'
            if pl.type not in DRIVABLE_TYPES or pl.id == 0:
                skipped.append(f'{where} ({pl.type})')
                continue
            along = (pl.id < 0) == (rule == 'RHT')
            if in_junction:
                along = overrides.get((str(road.id), int(pl.id)), along)
            try:
                centre = np.asarray(pl.centre_line, dtype=np.float64)[:, :2]
                bound = np.asarray(pl.boundary_line, dtype=np.float64)[:, :2]
                ref = np.asarray(pl.lane_reference_line, dtype=np.float64)[:, :2]
            except Exception as exc:
                raise MapError(f'{where}: cannot sample the lane geometry: {exc}') from exc
            if len(centre) < 2 or not np.isfinite(centre).all():
                raise MapError(f'{where}: fewer than 2 finite centre-line points')
            width = np.hypot(*(bound - ref).T)
            if not along:
                centre, width = centre[::-1], width[::-1]
            step = np.hypot(*np.diff(centre, axis=0).T)
            keep_pts = np.r_[True, step > 1e-9]
            centre, width = centre[keep_pts], width[keep_pts]
            if len(centre) < 2:
                raise MapError(f'{where}: the lane has zero length')
            idx = _simplify(centre, width)
            centre, width = centre[idx], width[idx]
            s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(centre, axis=0).T))]
            number = _user_number(pl.lane_xml)
            lane = Lane(index=len(lanes), road=str(road.id), section=sec_i, odr_id=int(pl.id), type=pl.type,
                        number=number if number is not None else -int(pl.id), centre=centre, s=s, width=width,
                        along=along)
            key_to_index[(str(road.id), sec_i, int(pl.id))] = lane.index
            lanes.append(lane)


def _link_lanes(lanes, key_to_index, road_by_id, junctions, source) -> None:
    """Neighbours and successors / predecessors along traffic."""
    # neighbours inside a lane section, in the driving direction: along the reference line id + 1 is on the
    # left; against it, id - 1. Only lanes driven the same way are neighbours.
    for lane in lanes:
        step = 1 if lane.along else -1
        for side, nid in (('left', lane.odr_id + step), ('right', lane.odr_id - step)):
            nb = key_to_index.get((lane.road, lane.section, nid), -1)
            if nb >= 0 and lanes[nb].along == lane.along:
                setattr(lane, side, nb)
    for lane in lanes:
        for key in _traffic_successors(lane, road_by_id, junctions, source):
            tgt = key_to_index.get(key, -1)
            if tgt >= 0 and tgt != lane.index and tgt not in lane.successors:
                lane.successors.append(tgt)
    for lane in lanes:
        for t in lane.successors:
            if lane.index not in lanes[t].predecessors:
                lanes[t].predecessors.append(lane.index)


def _traffic_successors(lane: Lane, road_by_id: dict, junctions: dict, source: str) -> list[tuple[str, int, int]]:
    """(road, section, lane id) keys the traffic of `lane` flows into: the next lane section, the linked road
    or the junction's connecting roads, at the lane's traffic end (its road's end if driven along the
    reference line, its start if against)."""
    road = road_by_id[lane.road]
    nsec = len(road.lane_sections)
    kind = 'successor' if lane.along else 'predecessor'
    lane_xml = next(pl.lane_xml for pl in road.lane_sections[lane.section].lanes if int(pl.id) == lane.odr_id)
    link = lane_xml.find('link')
    ids = [int(e.attrib['id']) for e in link.findall(kind)] if link is not None else []
    nxt = lane.section + (1 if lane.along else -1)
    if 0 <= nxt < nsec:
        return [(lane.road, nxt, i) for i in ids]
    rl = road.road_xml.find('link')
    end = rl.find(kind) if rl is not None else None
    if end is None:
        return []
    etype, eid = end.attrib.get('elementType'), end.attrib.get('elementId')
    if etype == 'road':
        if eid not in road_by_id:
            raise MapError(f'{source}: road {lane.road} {kind} link names missing road {eid}')
        osec = 0 if end.attrib.get('contactPoint', 'start') == 'start' else len(road_by_id[eid].lane_sections) - 1
        return [(eid, osec, i) for i in ids]
    if etype != 'junction':
        return []
    j = junctions.get(eid)
    if j is None:
        raise MapError(f'{source}: road {lane.road} {kind} link names missing junction {eid}')
    out = []
    for conn in j.findall('connection'):
        if conn.attrib.get('incomingRoad') != lane.road:
            continue
        other = conn.attrib.get('connectingRoad') or conn.attrib.get('linkedRoad')
        if other not in road_by_id:
            raise MapError(f'{source}: junction {eid} connection {conn.attrib.get("id")} names missing road {other}')
        osec = 0 if conn.attrib.get('contactPoint', 'start') == 'start' else len(road_by_id[other].lane_sections) - 1
        out += [(other, osec, int(ll.attrib['to'])) for ll in conn.findall('laneLink')
                if int(ll.attrib['from']) == lane.odr_id]
    return out


def parse_origin(text: str) -> str | tuple[float, float]:
    """The `map_origin` setting: 'auto' or 'x,y' [m]."""
    text = str(text).strip()
    if text == 'auto':
        return 'auto'
    try:
        x, y = (float(v) for v in text.split(','))
    except ValueError:
        raise MapError(f"map_origin must be 'auto' or 'x,y' in metres, got {text!r}") from None
    return x, y


def load_configured(map_path: str, site: str, origin: str = 'auto', *, projector: str = 'Local',
                    origin_lat: float = 0.0, origin_lon: float = 0.0) -> RoadMap:
    """The map a configuration names: `map_path` (.xodr or .osm) with `origin` and, for Lanelet2, the
    projector and its lat/lon origin; else the bundled map of `site`."""
    if not map_path:
        return RoadMap.for_site(site)
    return RoadMap.load(map_path, origin=parse_origin(origin), projector=projector, origin_lat=origin_lat,
                        origin_lon=origin_lon)


def load_for_config(cfg) -> RoadMap:
    """The map of a PredictorConfig (map_path, map_origin, map_projector, map_origin_lat / _lon, site)."""
    return load_configured(cfg.map_path, cfg.site, cfg.map_origin, projector=cfg.map_projector,
                           origin_lat=cfg.map_origin_lat, origin_lon=cfg.map_origin_lon)


def site_map_path(site: str, suffix: str = '.xodr') -> Path:
    """Path of the bundled map of `site` (`.xodr` OpenDRIVE or `.osm` Lanelet2): the ament share dir when
    installed, else the source tree."""
    if site not in SITES:
        raise MapError(f"unknown site {site!r}: expected one of {', '.join(SITES)}")
    if suffix not in MAP_SUFFIXES:
        raise MapError(f"unknown map suffix {suffix!r}: expected one of {', '.join(MAP_SUFFIXES)}")
    name = f'{site}{suffix}'
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory('flash_ros')) / 'config' / 'maps' / name
        if share.is_file():
            return share
    except Exception:  # not installed / no ament index: use the source tree
        pass
    src = Path(__file__).resolve().parents[2] / 'config' / 'maps' / name
    if not src.is_file():
        raise MapError(f'{src}: bundled map of {site} not found (run `make maps`)')
    return src
