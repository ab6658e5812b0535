"""Hypothesised goals of every agent and their target paths, from the lane graph (paper, "Goal and Path Extraction").

Goals of an agent depend only on its lane and where it is along it, and the map
is static, so every lane's goal *templates* (type, stable id, the route its
path follows) are worked out once per map and config by walking the lane graph;
a frame then only needs, per agent, a table lookup, one Frenet projection and the
row where each path starts in the precomputed route samples (the paths are read in
place, frame.TargetPaths). No Python loop runs over agents or goals.

Goal kinds (flash_ros.frame.GoalType):
- FOLLOW_LANE: the current lane and its successors (the through successor at a
  fork). Where a lane ends without a successor (I-80 acceleration lane 7) the
  route blends into the neighbour over the last `MERGE_LENGTH` metres.
- FOLLOW_OFFSET: the same route shifted by the agent's current lateral offset.
- CHANGE_LEFT / CHANGE_RIGHT: the neighbour lane's own follow route, from the
  agent's projection onto that lane (pure pursuit turns the jump into a lane change).
- ENTER: a change from a lane off the main carriageway (on-ramp, acceleration or
  auxiliary lane) into a main lane; found at the current lane or downstream along
  the follow route (up to `cfg.depth` lanes), where the route blends over
  `MERGE_LENGTH` metres from the start of the lane that has the neighbour.
- EXIT: any route that reaches an off-ramp lane (the follow route of the US-101
  auxiliary lane, a change into it, or a downstream change found within depth).
  Past the diverge no lane leads to the ramp, so EXIT disappears.

Goal ids name the destination (`goal_id`): 4 x the graph index of the lane where
the route ends, + 1 for FOLLOW_OFFSET, + 2 for a follow route that merges where
its lane ends. An agent moving from one lane (section) to its successor keeps
its ids, and so does a goal whose type changes when the agent's own lane flips
half-way through a lane change (CHANGE_LEFT into 2 -> FOLLOW_LANE of 2).

Forks and merges come from the graph's topology (`_Topology`), not from lane
types: every other branch of a fork within `cfg.depth` lanes is an EXIT.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.config import GoalConfig
from flash_ros.frame import CURVATURE_CHORD, AgentState, GoalType, TargetPaths
from flash_ros.jit import maximum, njit, path_point
from flash_ros.map.roadmap import RoadMap

#: Length over which a merge or a downstream lane change blends between centre lines [m] (about 3.5 s at 17 m/s).
MERGE_LENGTH = 60.0
#: Centre lines of linked lanes farther apart than this at the link [m] are blended, not joined (pyxodr's
#: sampling leaves up to ~0.1 m between lane sections; a lane drop linked to its neighbour leaves 1.75 m).
JOIN_GAP = 0.5
#: Route samples kept before a lane start, for agents that project slightly upstream of it [m].
PRE_MARGIN = 20.0
#: Paths start within half this distance of the agent's projection [m] (route tables are sampled this finely).
START_RESOLUTION = 0.05
#: Dense sampling step of route construction [m].
_DENSE = 0.5


@dataclass
class GoalSet:
    """Goals of all agents of one frame, rows grouped by agent (agents in input order)."""

    agent: np.ndarray  # (m,) int64 index into the AgentState
    goal_id: np.ndarray  # (m,) uint32, stable across frames for the same agent
    goal_type: np.ndarray  # (m,) uint8 GoalType
    lane: np.ndarray  # (m,) int64 target lane index
    paths: TargetPaths  # target paths from the agent's projection, with the route's curvature (left > 0)
    offset: np.ndarray  # (m,) float64 lateral offset applied to the path (FOLLOW_OFFSET), else 0

    def __len__(self) -> int:
        return len(self.agent)

    @property
    def path(self) -> np.ndarray:
        """(m, P, 2) target paths (built on each access: the predictor reads `paths` in place)."""
        return self.paths.dense()

    @property
    def kappa(self) -> np.ndarray | None:
        """(m, P) signed curvature of the route at each path point (built on each access)."""
        return self.paths.dense_kappa()

    def take(self, index) -> GoalSet:
        return GoalSet(agent=self.agent[index], goal_id=self.goal_id[index], goal_type=self.goal_type[index],
                       lane=self.lane[index], paths=self.paths.take(index), offset=self.offset[index])


def empty_goalset(n_points: int) -> GoalSet:
    z = np.zeros(0, np.int64)
    return GoalSet(z, np.zeros(0, np.uint32), np.zeros(0, np.uint8), z,
                   TargetPaths.of_arrays(np.zeros((0, n_points, 2)), np.zeros((0, n_points))), np.zeros(0))


# --------------------------------------------------------------------- routes
@dataclass(frozen=True)
class _Piece:
    lane: int
    s0: float
    s1: float
    blend_to: int = -1  # neighbour lane the piece blends into (same lane section, same s)
    lane_end: bool = False  # the blend is the merge of a lane that ends (not a chosen lane change)


def _carriageway_width(rm: RoadMap, lane: int) -> int:
    """Lanes driven the same way side by side with `lane` in its lane section (itself included)."""
    n, seen = 1, {lane}
    for side in ('left', 'right'):
        i = getattr(rm.lanes[lane], side)
        while i >= 0 and i not in seen:
            seen.add(i)
            n += 1
            i = getattr(rm.lanes[i], side)
    return n


def _turn(rm: RoadMap, a: int, b: int) -> float:
    """|heading change| from the end of lane a to the start of lane b [rad]."""
    _, ha = rm.point_at(np.array([a]), np.array([rm.lanes[a].length]))
    _, hb = rm.point_at(np.array([b]), np.array([0.0]))
    return float(abs((hb[0] - ha[0] + np.pi) % (2 * np.pi) - np.pi))


class _Topology:
    """Forks and merges of the lane graph, whatever the lane types say.

    At a lane with several successors (a fork) the *through* successor is the one not typed as an
    off-ramp, on the widest carriageway (most lanes side by side), turning least; every other successor
    leaves the carriageway: it and the lanes it leads to (while they have no other predecessor) are exit
    lanes. Likewise at a merge (a lane with several predecessors) every predecessor but the through one
    joins the carriageway: it and the lanes leading to it (while they have no other successor) are
    off the main carriageway, so a change or a follow route from them into a main lane is an ENTER.
    Lanes typed offRamp are exit lanes and lanes of non-main types (MAINLINE_TYPES) off the main
    carriageway, as on the NGSIM maps.
    """

    def __init__(self, rm: RoadMap):
        n = len(rm.lanes)
        self.exit = np.array([ln.type == 'offRamp' for ln in rm.lanes])
        self.main = np.array([ln.mainline for ln in rm.lanes])
        self.joins = np.zeros(n, bool)  # lanes of a branch that joins the carriageway at a merge
        #: successors of every lane, the through one first
        self.succ = [sorted(ln.successors, key=lambda b, a=ln.index: self._rank(rm, b, _turn(rm, a, b)))
                     for ln in rm.lanes]
        for ln in rm.lanes:
            for b in self.succ[ln.index][1:]:
                for i in self._chain(rm, b, 'successors', 'predecessors'):
                    self.exit[i] = True
            if len(ln.predecessors) > 1:
                preds = sorted(ln.predecessors, key=lambda a, b=ln.index: self._rank(rm, a, _turn(rm, a, b)))
                for a in preds[1:]:
                    for i in self._chain(rm, a, 'predecessors', 'successors'):
                        self.main[i] = False
                        self.joins[i] = True

    @staticmethod
    def _rank(rm: RoadMap, lane: int, turn: float) -> tuple:
        """Sort key of a branch: through first (not an off-ramp, widest carriageway, least turn, lowest index)."""
        return rm.lanes[lane].type == 'offRamp', -_carriageway_width(rm, lane), round(turn, 3), lane

    @staticmethod
    def _chain(rm: RoadMap, lane: int, onward: str, back: str) -> list[int]:
        """`lane` and the lanes along `onward` while each is the only lane arriving at the next."""
        out = [lane]
        while True:
            nxt = getattr(rm.lanes[out[-1]], onward)
            if len(nxt) != 1 or len(getattr(rm.lanes[nxt[0]], back)) != 1 or nxt[0] in out:
                return out
            out.append(nxt[0])


class _Planner:
    """Lane-graph walks of one map (load-time Python; results are cached tables)."""

    def __init__(self, rm: RoadMap, need: float):
        self.rm = rm
        self.need = need  # route length wanted past the start lane's end
        self.topo = _Topology(rm)

    def reaches_exit(self, chain: list[int]) -> bool:
        return bool(self.topo.exit[chain].any())

    def chain(self, lane: int, limit: bool = True) -> list[int]:
        """Successor chain from `lane` (the through successor at forks), `need` metres long unless not `limit`."""
        rm = self.rm
        out, total = [lane], 0.0
        while total < self.need or not limit:
            succ = self.topo.succ[out[-1]]
            if not succ:
                break
            nxt = succ[0]
            if nxt in out:
                break
            out.append(nxt)
            total += rm.lanes[nxt].length
        return out

    def branches(self, lane: int, depth: int, s_from: float = 0.0) -> list[list[_Piece]]:
        """Routes that leave the through chain of `lane` at a fork within `depth` lanes: follow the chain to
        the fork, take the other successor, follow on."""
        rm = self.rm
        chain = self.chain(lane)[:depth]
        out = []
        for k, at in enumerate(chain):
            for b in self.topo.succ[at][1:]:
                head = [_Piece(i, s_from if j == 0 else 0.0, rm.lanes[i].length) for j, i in enumerate(chain[:k + 1])]
                out.append(head + self.follow(b))
        return out

    def follow(self, lane: int, s_from: float = 0.0, depth_left: int = 4) -> list[_Piece]:
        """Pieces of the follow route; a dead end merges into a neighbour (left first) when it has one."""
        rm = self.rm
        chain = self.chain(lane)
        pieces = []
        for k, i in enumerate(chain):
            s0, s1 = s_from if k == 0 else 0.0, rm.lanes[i].length
            nxt = chain[k + 1] if k + 1 < len(chain) else -1
            if nxt >= 0 and self.gap(i, nxt) > JOIN_GAP:
                # a lane link between lanes that do not meet (a lane drop written as a link to the
                # neighbour): blend into the successor over MERGE_LENGTH instead of jumping
                b = max(s0, s1 - MERGE_LENGTH)
                pieces += [_Piece(i, s0, b), _Piece(i, b, s1, blend_to=nxt, lane_end=True)]
            else:
                pieces.append(_Piece(i, s0, s1))
        last = rm.lanes[chain[-1]]
        ahead = sum(p.s1 - p.s0 for p in pieces[1:])
        if not last.successors and ahead < self.need and depth_left > 0:
            # a lane that ends beside a continuing neighbour merges into it (not at the end of the map)
            nb = next((i for i in (last.left, last.right) if i >= 0 and rm.lanes[i].successors), -1)
            if nb >= 0:
                start = max(pieces[-1].s0, last.length - MERGE_LENGTH)
                pieces[-1] = _Piece(last.index, pieces[-1].s0, start)
                pieces.append(_Piece(last.index, start, last.length, blend_to=nb, lane_end=True))
                pieces += self.follow(nb, last.length, depth_left - 1)
        return [p for p in pieces if p.s1 > p.s0 + 1e-9 or p is pieces[0]]

    def gap(self, a: int, b: int) -> float:
        """Distance from the end of lane a's centre line to the start of lane b's [m]."""
        pa, _ = self.rm.point_at(np.array([a]), np.array([self.rm.lanes[a].length]))
        pb, _ = self.rm.point_at(np.array([b]), np.array([0.0]))
        return float(np.hypot(*(pb[0] - pa[0])))

    def change_downstream(self, lane: int, at: int, target: int) -> list[_Piece]:
        """Follow `lane` up to the start of chain lane `at`, blend into `target` over MERGE_LENGTH, follow on."""
        rm = self.rm
        chain = self.chain(lane)
        k = chain.index(at)
        pieces = [_Piece(i, 0.0, rm.lanes[i].length) for i in chain[:k]]
        b = min(MERGE_LENGTH, rm.lanes[at].length)
        pieces.append(_Piece(at, 0.0, b, blend_to=target))
        return pieces + self.follow(target, b)

    def chain_of(self, pieces: list[_Piece]) -> list[int]:
        """Lanes a route visits, continued without length limit along successors (and merges) to its end."""
        return self.route_end(pieces)[0]

    def route_end(self, pieces: list[_Piece]) -> tuple[list[int], bool]:
        """(lanes visited to the route's far end, whether it merges where a lane ends on the way)."""
        out = self.chain_of_pieces(pieces)
        saved, self.need = self.need, np.inf
        try:
            tail = self.follow(out[-1])
        finally:
            self.need = saved
        merges = any(p.lane_end for p in pieces) or any(p.lane_end for p in tail)
        return out + [i for i in self.chain_of_pieces(tail) if i not in out], merges

    @staticmethod
    def chain_of_pieces(pieces: list[_Piece]) -> list[int]:
        out = []
        for p in pieces:
            for i in (p.lane, p.blend_to):
                if i >= 0 and i not in out:
                    out.append(i)
        return out

    def dense(self, pieces: list[_Piece]) -> np.ndarray:
        """Dense (n, 2) polyline of a route (pieces sampled every _DENSE m, blends by smoothstep)."""
        rm = self.rm
        pts = []
        for p in pieces:
            n = max(int(np.ceil((p.s1 - p.s0) / _DENSE)), 1)
            s = p.s0 + (p.s1 - p.s0) * np.arange(n) / n
            xy, _ = rm.point_at(np.full(n, p.lane), s)
            if p.blend_to >= 0:
                w = (s - p.s0) / max(p.s1 - p.s0, 1e-9)
                w = w * w * (3.0 - 2.0 * w)
                sb, _ = rm.frenet(np.full(n, p.blend_to), xy[:, 0], xy[:, 1])
                xb, _ = rm.point_at(np.full(n, p.blend_to), sb)
                xy = xy + w[:, None] * (xb - xy)
            pts.append(xy)
        last = pieces[-1]
        end_lane = last.blend_to if last.blend_to >= 0 else last.lane
        if last.blend_to >= 0:
            xy_end, _ = rm.point_at(np.array([last.lane]), np.array([last.s1]))
            sb, _ = rm.frenet(np.array([end_lane]), xy_end[:, 0], xy_end[:, 1])
            end, _ = rm.point_at(np.array([end_lane]), sb)
        else:
            end, _ = rm.point_at(np.array([end_lane]), np.array([last.s1]))
        pts.append(end)
        xy = np.concatenate(pts)
        keep = np.r_[True, np.hypot(*np.diff(xy, axis=0).T) > 1e-6]
        return xy[keep]


def _resample(dense: np.ndarray, h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points and left normals every h m from arc length -PRE_MARGIN, extrapolated straight past both ends."""
    seg = np.diff(dense, axis=0)
    ln = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.r_[0.0, np.cumsum(ln)]
    u = -PRE_MARGIN + h * np.arange(n)
    k = np.clip(np.searchsorted(cum, u, side='right') - 1, 0, len(seg) - 1)
    dirs = seg / ln[:, None]
    pts = dense[k] + (u - cum[k])[:, None] * dirs[k]
    normals = np.stack([-dirs[k, 1], dirs[k, 0]], axis=1)
    return pts, normals


def resample_uniform(paths: np.ndarray, h: float) -> np.ndarray:
    """Paths (m, P, 2) re-sampled every `h` m of their own arc length from their first point (vectorised).

    A shifted (offset) polyline is not uniform where the base route bends: at a kink the
    normals turn and the step on the outside grows by |offset| x the turn angle (about 9 cm
    for 1 m at a lane-section join). Past the far end the last segment is extended straight.
    """
    m, p, _ = paths.shape
    if m == 0 or p < 2:
        return paths
    d = np.diff(paths, axis=1)
    step = np.hypot(d[..., 0], d[..., 1])  # (m, P-1)
    cum = np.empty((m, p + 1))
    cum[:, 0] = 0.0
    np.cumsum(step, axis=1, out=cum[:, 1:p])
    # one more point per row, straight on past the end, far enough for every target
    last = d[:, -1] / np.maximum(step[:, -1:], 1e-12)
    reach = np.maximum(h * p - cum[:, p - 1], h)
    cum[:, p] = cum[:, p - 1] + reach
    ext = paths[:, -1] + reach[:, None] * last
    # np.interp over all rows at once: row r's arc lengths shifted by r x (a span longer than any row)
    span = float(cum[:, p].max()) + 1.0
    base = span * np.arange(m)[:, None]
    xp = (cum + base).ravel()
    x = (h * np.arange(p)[None, :] + base).ravel()
    out = np.empty_like(paths)
    for c in (0, 1):
        fp = np.concatenate([paths[..., c], ext[:, c:c + 1]], axis=1).ravel()
        out[..., c] = np.interp(x, xp, fp).reshape(m, p)
    return out


@njit
def _expand_templates(lane, x, y, tmpl_start, tmpl_count, by_id, use_by_id):
    """(agent (m,), template (m,)) of every goal: each agent on the map (lane >= 0, finite position) gets its
    lane's templates, in template order or (use_by_id) in goal-id order through the permutation `by_id`."""
    n = lane.size
    m = 0
    for i in range(n):
        if lane[i] >= 0 and np.isfinite(x[i]) and np.isfinite(y[i]):
            m += tmpl_count[lane[i]]
    agent, tmpl = np.empty(m, np.int64), np.empty(m, np.int64)
    j = 0
    for i in range(n):
        if lane[i] >= 0 and np.isfinite(x[i]) and np.isfinite(y[i]):
            st = tmpl_start[lane[i]]
            for r in range(tmpl_count[lane[i]]):
                agent[j] = i
                tmpl[j] = by_id[st + r] if use_by_id else st + r
                j += 1
    return agent, tmpl


@njit
def _window_rows(s0, route, h, q, k, n_points, pre_margin, fine_row, start):
    """Rows of the route tables where each path starts: the fine sample nearest the projection s0 (finite) from
    -pre_margin, as fine_row (path point j is fine[fine_row + j]) and start (the coarse sample: `normals`, `kappa`)."""
    last = (k - n_points) * q
    for r in range(s0.size):
        u = (maximum(s0[r], -pre_margin) + pre_margin) / h  # in samples of `spacing` from the route table start
        j = min(int(np.rint(u * q)), last)
        i0, phase = j // q, j % q
        fine_row[r] = (route[r] * q + phase) * k + i0
        start[r] = route[r] * k + i0


def warm_kernels() -> None:
    """Compile (or load from the cache) the goal kernels on one agent with one template."""
    one = np.ones(1, np.int64)
    zero = np.zeros(1, np.int64)
    _expand_templates(zero, np.zeros(1), np.zeros(1), zero, one, zero, True)
    _window_rows(np.zeros(1), zero, 1.0, 2, 10, 3, PRE_MARGIN, np.empty(1, np.int64), np.empty(1, np.int64))
    _bent_rows(np.zeros((3, 2)), zero, np.zeros((3, 2)), zero, np.ones(1), zero, 3, 1.0, np.zeros(1, np.bool_))
    TargetPaths(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((0, 3, 2)), zero, zero, np.ones(1), 3).dense()


@njit
def _bent_rows(fine, fine_row, normals, start, offset, rows, n_points, h, bent):
    """bent[r]: a step of path rows[r] shifted by offset x its route's normals (point q: fine[fine_row + q] +
    normals[start + q] * offset, `path_point`) differs from h by more than 1e-3 h (a bend or kink on the way). The
    step's length is sqrt(dx^2 + dy^2), within an ulp of hypot's and cheaper."""
    own = np.zeros((1, 1, 2))  # every row is a run of the route table
    for r in range(rows.size):
        i = rows[r]
        px, py = path_point(fine, normals, own, fine_row, start, offset, i, 0)
        for q in range(1, n_points):
            x, y = path_point(fine, normals, own, fine_row, start, offset, i, q)
            dx, dy = x - px, y - py
            if abs(np.sqrt(dx * dx + dy * dy) - h) > 1e-3 * h:
                bent[r] = True
                break
            px, py = x, y


def chord_curvature(pts: np.ndarray, h: float) -> np.ndarray:
    """Signed curvature (left > 0) at every point of a polyline sampled every h m: cross(u, v) / chord^3 of the
    chords u, v of CURVATURE_CHORD metres before and after the point (the sine of their angle over the chord);
    within a chord of an end, the nearest point with both chords."""
    n = len(pts)
    w = max(min(int(round(CURVATURE_CHORD / h)), (n - 1) // 2), 1)
    i = np.clip(np.arange(n), w, max(n - 1 - w, w))
    u = pts[i] - pts[i - w]
    v = pts[np.minimum(i + w, n - 1)] - pts[i]
    return (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]) / (w * h) ** 3


@dataclass
class _Tables:
    """Per-lane goal templates and per-route sample tables for one (map, config)."""

    tmpl_start: np.ndarray  # (n_lanes,) first template of a lane
    tmpl_count: np.ndarray  # (n_lanes,)
    t_type: np.ndarray  # (T,) uint8
    t_id: np.ndarray  # (T,) uint32
    t_lane: np.ndarray  # (T,) target lane
    t_start_lane: np.ndarray  # (T,) lane the agent is projected on (route starts at its s = 0)
    t_offset: np.ndarray  # (T,) bool: FOLLOW_OFFSET
    t_route: np.ndarray  # (T,) row of `samples`
    t_by_id: np.ndarray  # (T,) template indices with each lane's templates in goal-id order
    fine: np.ndarray  # (R * Q * K, 2): row (r * Q + p) * K + i is route r at arc -PRE_MARGIN + (i + p / Q) spacing
    normals: np.ndarray  # (R * K, 2) left unit normals every `spacing` metres
    kappa: np.ndarray  # (R * K,) route curvature every `spacing` m, rows as normals
    k: int  # samples per route at `spacing`
    q: int  # fine samples per `spacing`
    n_points: int  # P
    spacing: float


def _goal_kind(main: np.ndarray, src: int, dst: int, src_exit: bool, dst_exit: bool, side: str) -> GoalType:
    if not main[src] and main[dst]:
        return GoalType.ENTER
    if dst_exit and not src_exit:
        return GoalType.EXIT
    return GoalType.CHANGE_LEFT if side == 'left' else GoalType.CHANGE_RIGHT


def goal_id(destination: int, offset: bool = False, lane_end: bool = False) -> int:
    """Stable id of a goal: 4 x the graph index of the lane its route ends in, + 1 if offset, + 2 if it merges
    where a lane ends.

    The id names the destination, not the manoeuvre, so a goal keeps its id (and
    the predictor its posterior) while the agent's own lane changes under it: a
    CHANGE_LEFT into NGSIM lane 2 becomes FOLLOW_LANE of lane 2 once the vehicle
    is counted in lane 2, and both routes end in the same last lane of lane 2.
    Different destinations have different ids on any map (graph indices are
    unique; NGSIM lane numbers are not used). Only a lane that ends can have two
    centre-line routes to the same destination (merge now = ENTER, merge at the
    end = FOLLOW_LANE), hence the +2 variant.
    """
    return 4 * int(destination) + (1 if offset else (2 if lane_end else 0))


def _lane_goals(rm: RoadMap, plan: _Planner, li: int, depth: int) -> list[tuple]:
    """Goal templates of lane `li`: (type, id, target lane, projection lane, offset?, route pieces), ids unique."""
    lane = rm.lanes[li]
    main = plan.topo.main
    out: list[tuple] = []
    seen: set[int] = set()

    def add(gtype: GoalType, pieces: list[_Piece], target: int, start: int, offset: bool = False) -> None:
        chain, merges = plan.route_end(pieces)
        gid = goal_id(chain[-1], offset, merges)
        if gid not in seen:
            seen.add(gid)
            out.append((gtype, gid, target, start, offset, pieces))

    follow = plan.follow(li)
    own_chain = plan.chain_of(follow)
    own_exit = plan.reaches_exit(own_chain)
    if own_exit:
        kind = GoalType.EXIT
    elif plan.topo.joins[li] and main[own_chain].any():
        kind = GoalType.ENTER  # a branch that joins the carriageway through the graph (a merge)
    else:
        kind = GoalType.FOLLOW_LANE
    add(kind, follow, li, li)
    add(GoalType.FOLLOW_OFFSET, follow, li, li, offset=True)
    # every other branch at a fork of the own chain within depth leaves the carriageway: an EXIT
    for route in plan.branches(li, depth):
        add(GoalType.EXIT, route, li, li)
    for side, nb in (('left', lane.left), ('right', lane.right)):
        if nb >= 0:
            nf = plan.follow(nb)
            nb_exit = plan.reaches_exit(plan.chain_of(nf))
            if main[li] and not main[nb] and not nb_exit:
                continue  # from the main road into an acceleration lane that only merges back: not a goal
            add(_goal_kind(main, li, nb, own_exit, nb_exit, side), nf, nb, nb)
            for route in plan.branches(nb, depth - 1):  # a change, then a fork's other branch
                add(GoalType.EXIT, route, nb, nb)
    # downstream lanes of the follow route (up to `depth` lanes in all): changes that enter or exit
    for at in plan.chain(li)[1:depth]:
        for side, nb in (('left', rm.lanes[at].left), ('right', rm.lanes[at].right)):
            if nb < 0:
                continue
            at_exit = plan.reaches_exit(plan.chain_of(plan.follow(at)))
            nb_exit = plan.reaches_exit(plan.chain_of(plan.follow(nb)))
            kind = _goal_kind(main, at, nb, at_exit, nb_exit, side)
            if kind in (GoalType.ENTER, GoalType.EXIT):
                add(kind, plan.change_downstream(li, at, nb), nb, li)
    return out


def build_tables(rm: RoadMap, cfg: GoalConfig) -> _Tables:
    """Walk the lane graph once: templates of every lane and the sample table of every distinct route."""
    h = float(cfg.path_spacing)
    n_points = int(round(cfg.path_length / h)) + 1
    plan = _Planner(rm, cfg.path_length + 10.0)
    routes: dict[tuple, int] = {}
    dense_routes: list[np.ndarray] = []

    def route_id(pieces: list[_Piece]) -> int:
        key = tuple(pieces)
        if key not in routes:
            routes[key] = len(dense_routes)
            dense_routes.append(plan.dense(pieces))
        return routes[key]

    rows: list[tuple[int, int, int, int, int, bool, int]] = []  # lane, type, id, target, start, offset, route
    starts, counts = [], []
    for lane in rm.lanes:
        mine = _lane_goals(rm, plan, lane.index, cfg.depth)
        starts.append(len(rows))
        counts.append(len(mine))
        rows += [(lane.index, int(g), gid, tgt, st, off, route_id(pieces)) for g, gid, tgt, st, off, pieces in mine]

    longest = max(float(np.hypot(*np.diff(d, axis=0).T).sum()) for d in dense_routes)
    k = int(np.ceil((PRE_MARGIN + longest) / h)) + n_points + 2
    q = max(int(np.ceil(h / START_RESOLUTION)), 1)
    fine = np.empty((len(dense_routes), q, k, 2))
    normals = np.empty((len(dense_routes), k, 2))
    kappa = np.empty((len(dense_routes), k))
    for r, d in enumerate(dense_routes):
        pts, _ = _resample(d, h / q, k * q)
        # phase-major so that every path is one contiguous run of rows (cache-friendly gather)
        fine[r] = pts.reshape(k, q, 2).transpose(1, 0, 2)
        coarse, normals[r] = _resample(d, h, k)
        kappa[r] = chord_curvature(coarse, h)
    cols = list(zip(*rows, strict=True))
    fine = fine.reshape(-1, 2)
    normals = normals.reshape(-1, 2)
    kappa = kappa.reshape(-1)
    t_id = np.array(cols[2], np.uint32)
    return _Tables(
        tmpl_start=np.array(starts, np.int64), tmpl_count=np.array(counts, np.int64),
        t_type=np.array(cols[1], np.uint8), t_id=t_id, t_lane=np.array(cols[3], np.int64),
        t_start_lane=np.array(cols[4], np.int64), t_offset=np.array(cols[5], bool),
        t_route=np.array(cols[6], np.int64), t_by_id=np.lexsort((t_id, np.array(cols[0], np.int64))),
        fine=fine, normals=normals, kappa=kappa, k=k, q=q, n_points=n_points, spacing=h)


def tables_for(rm: RoadMap, cfg: GoalConfig) -> _Tables:
    """Cached `build_tables` (per map object and goal config values)."""
    key = (cfg.depth, float(cfg.path_length), float(cfg.path_spacing))
    cache = rm.__dict__.setdefault('_goal_tables', {})
    if key not in cache:
        cache[key] = build_tables(rm, cfg)
    return cache[key]


def lane_templates(rm: RoadMap, lane: int, cfg: GoalConfig | None = None) -> list[tuple[GoalType, int, int]]:
    """(goal type, goal id, target lane) of the goals an agent in `lane` gets: for docs, tests and debugging."""
    t = tables_for(rm, cfg or GoalConfig())
    sl = slice(t.tmpl_start[lane], t.tmpl_start[lane] + t.tmpl_count[lane])
    return [(GoalType(a), int(b), int(c)) for a, b, c in zip(t.t_type[sl], t.t_id[sl], t.t_lane[sl], strict=True)]


def extract_goals(roadmap: RoadMap, agents: AgentState, cfg: GoalConfig, by_id: bool = False) -> GoalSet:
    """Goals and target paths of every agent on the map, vectorised.

    Agents with lane -1 (off the map) or a non-finite position get no goals. With `by_id` each
    agent's goals come in goal-id order (else in template order: follow, offset, changes, ...).
    """
    t = tables_for(roadmap, cfg)
    lane = np.asarray(agents.lane, dtype=np.int64)
    n_lanes = len(roadmap.lanes)
    if lane.size and lane.max() >= n_lanes:
        raise IndexError(f'extract_goals: agent lane {lane.max()} is not a lane of {roadmap.source} ({n_lanes})')
    x_all = np.ascontiguousarray(agents.x, np.float64)
    y_all = np.ascontiguousarray(agents.y, np.float64)
    agent, tmpl = _expand_templates(np.ascontiguousarray(lane), x_all, y_all, t.tmpl_start, t.tmpl_count, t.t_by_id,
                                    bool(by_id))
    m = agent.size
    if m == 0:
        return empty_goalset(t.n_points)
    x, y = x_all[agent], y_all[agent]
    start_lane = t.t_start_lane[tmpl]
    s0, d0 = roadmap.frenet(start_lane, x, y)
    is_off = t.t_offset[tmpl]
    if cfg.offset_min > 0.0:
        keep = ~is_off | (np.abs(d0) >= cfg.offset_min)
        agent, tmpl, s0, d0, is_off = agent[keep], tmpl[keep], s0[keep], d0[keep], is_off[keep]
    offset = np.where(is_off, d0, 0.0)
    h, k, q, n_points = t.spacing, t.k, t.q, t.n_points
    route = t.t_route[tmpl]
    # Each path is the run of P fine samples (every q-th along the arc, phase-major rows) from the one nearest
    # the projection, read in place (TargetPaths): no per-frame copy of the (m, P, 2) block.
    fine_row, start = np.empty(route.size, np.int64), np.empty(route.size, np.int64)
    _window_rows(s0, route, float(h), int(q), int(k), int(n_points), PRE_MARGIN, fine_row, start)
    shift = offset.copy()
    own = np.zeros((0, n_points, 2))
    rows = np.flatnonzero(offset)
    if rows.size:
        # shifted by offset x the route's normals where the rollout reads them; only paths whose steps are then
        # not uniform (a bend or kink on the way) are re-sampled, as paths of their own
        bent = np.zeros(rows.size, bool)
        _bent_rows(t.fine, fine_row, t.normals, start, offset, rows, n_points, h, bent)
        if bent.any():
            sel = rows[bent]
            dense = TargetPaths(t.fine, t.normals, own, fine_row[sel], start[sel], offset[sel], n_points).dense()
            own = resample_uniform(dense, h)
            fine_row[sel] = -1 - np.arange(sel.size)
            shift[sel] = 0.0
    paths = TargetPaths(points=t.fine, normals=t.normals, own=own, row=fine_row, normal_row=start, shift=shift,
                        n_points=n_points, kappa=t.kappa, kappa_row=start)
    return GoalSet(agent=agent, goal_id=t.t_id[tmpl], goal_type=t.t_type[tmpl], lane=t.t_lane[tmpl], paths=paths,
                   offset=offset)
