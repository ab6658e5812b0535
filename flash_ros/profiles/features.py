"""Motion-profile features of every (agent, goal) pair of a frame (paper, "Motion Profile Prediction").

The same function serves the node (each cycle) and training (each sampled frame of
a recording), so the networks see at run time exactly what they were trained on.

Definitions (all vectorised over the m goal rows x n agents of the frame):
- Neighbours: other agents whose centre is within `cfg.radius` (60 m) of the agent.
- Lane membership uses the lane graph, not raw lane indices: a lane "line" of lane L
  is L plus the lanes reachable from it by successor / predecessor links (up to
  `LINE_DEPTH` steps each way), so a vehicle 40 m ahead in the next road section of
  the same lane still counts as in that lane.
- Front agents (up to 3, nearest first): neighbours in the *followed* lane line whose
  centre is ahead, i.e. with a positive projection on the agent's heading. For the
  follow family the followed lane is the goal's lane; for the change family it is the
  agent's current lane (the lane it is leaving). Features: speed, acceleration, class
  code, bumper-to-bumper gap along the heading [m].
- Side agents (change family only, up to 3, nearest centre first): neighbours in the
  lane line of the goal's target lane, i.e. only on the side the change goes to.
  Features: +1 ahead / -1 behind, centre-to-centre distance, shortest distance between
  the two oriented boxes (0 if they overlap), speed, acceleration, class code, and the
  side, +1 left / -1 right (the paper lists it): the change's direction for CHANGE_LEFT /
  CHANGE_RIGHT, the sign of the offset across the heading for ENTER / EXIT.
- Stream trend (one per agent, every row of the agent): the mean 2-s speed gain (the ego block's
  `speed_gain_2s`) of the other agents in view, i.e. every agent of the frame whose centre is within
  `cfg.radius` (Euclidean, any lane, on the map or not), and a flag, 1 if at least one is in view, else 0
  with the mean 0. Causal: the gains come from the histories. An agent without a finite gain is not
  counted; without histories (`mean_speed` None) every gain is 0, as in the ego block.
- Routing: FOLLOW_LANE and FOLLOW_OFFSET go to the follow family; CHANGE_LEFT and
  CHANGE_RIGHT to the change family. ENTER and EXIT are decided by the geometry:
  a change if the target lane is not on the agent's current lane line (a merge from
  an on-ramp, a move into an exit lane), a follow otherwise (an exit lane the agent is
  already in). Off-map agents (lane -1) have no lane line, hence no front agents.

The kinematics in the AgentState (speed, acceleration, the ego's mean speeds over the
last 0.5, 1 and 2 s, read as speed gains) are causal and come from one function for node and training alike,
`core.history.kinematics`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.config import FeatureConfig
from flash_ros.frame import AgentState, GoalType
from flash_ros.jit import njit
from flash_ros.profiles.layout import (
    FRONT_START,
    MAX_FRONT,
    MAX_SIDE,
    MEAN_SPEED_WINDOWS,
    N_EGO,
    N_FEATURES,
    N_FOLLOW,
    N_FRONT,
    N_SIDE,
    SIDE_START,
    TREND_START,
    ProfileInputs,
    empty_inputs,
)

#: Successor / predecessor steps that still count as the same lane line.
LINE_DEPTH = 3
#: Column of `AgentState.mean_speed` whose speed gain the stream trend averages (the 2-s window).
TREND_WINDOW = MEAN_SPEED_WINDOWS.index(2.0)
_FOLLOW_TYPES = (int(GoalType.FOLLOW_LANE), int(GoalType.FOLLOW_OFFSET))
_CHANGE_TYPES = (int(GoalType.CHANGE_LEFT), int(GoalType.CHANGE_RIGHT))
_GEOMETRIC_TYPES = (int(GoalType.ENTER), int(GoalType.EXIT))


class FeatureError(ValueError):
    """Inputs of the feature extraction are inconsistent."""


# --------------------------------------------------------------------------- lane lines

def lane_lines(roadmap) -> np.ndarray:
    """(L, L) bool: lane j is on lane i's line (i itself, or linked within LINE_DEPTH steps either way).

    Cached on the roadmap object (lanes do not change after loading).
    """
    cached = getattr(roadmap, '_flash_lane_lines', None)
    if cached is not None:
        return cached
    lanes = roadmap.lanes
    n = len(lanes)
    step = np.zeros((n, n), bool)
    for i, lane in enumerate(lanes):
        for j in list(getattr(lane, 'successors', ()) or ()) + list(getattr(lane, 'predecessors', ()) or ()):
            j = int(j)
            if 0 <= j < n:
                step[i, j] = step[j, i] = True
    reach = np.eye(n, dtype=bool)
    frontier = reach.copy()
    for _ in range(LINE_DEPTH):
        frontier = (frontier.astype(np.int32) @ step.astype(np.int32)) > 0
        reach |= frontier
    # a lane line must not reach across to a parallel lane through a merge/diverge chain:
    # keep only lanes linked along (succ/pred) paths, which the walk above does; done.
    try:
        roadmap._flash_lane_lines = reach
    except AttributeError:  # slots or frozen: recompute each call
        pass
    return reach


# --------------------------------------------------------------------------- geometry

def _corners_xy(x, y, c, s, length, width) -> tuple[np.ndarray, np.ndarray]:
    """(k, 4) corner x and y of oriented boxes, counter-clockwise, from the heading's cosine and sine."""
    hl, hw = 0.5 * np.asarray(length, np.float64), 0.5 * np.asarray(width, np.float64)
    px = _LX[None, :] * hl[:, None]
    py = _LY[None, :] * hw[:, None]
    c, s = c[:, None], s[:, None]
    cx = np.asarray(x, np.float64)[:, None] + c * px - s * py
    cy = np.asarray(y, np.float64)[:, None] + s * px + c * py
    return cx, cy


_LX = np.array([1.0, -1.0, -1.0, 1.0])
_LY = np.array([1.0, 1.0, -1.0, -1.0])


def box_corners(x, y, yaw, length, width, cs=None) -> np.ndarray:
    """(k, 4, 2) corners of oriented boxes, counter-clockwise; `cs` = (cos(yaw), sin(yaw)) if already known."""
    c, s = (np.cos(yaw), np.sin(yaw)) if cs is None else cs
    return np.stack(_corners_xy(x, y, c, s, length, width), axis=-1)


def _point_box_dist(px, py, cx, cy, yaw, hl, hw, cs=None) -> np.ndarray:
    """Distance from points (k, P) to boxes (k, 1) given by centre, heading and half sizes; 0 inside."""
    c, s = (np.cos(yaw), np.sin(yaw)) if cs is None else cs
    rx, ry = px - cx, py - cy
    qx = np.abs(rx * c + ry * s) - hl
    qy = np.abs(-rx * s + ry * c) - hw
    return np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))


def box_distance(xa, ya, ha, la, wa, xb, yb, hb, lb, wb) -> np.ndarray:
    """Shortest distance between oriented boxes a and b, per pair (k,); 0 where they overlap.

    Two disjoint convex polygons are closest at a vertex of one of them, so the
    distance is the smallest vertex-to-box distance both ways; overlap is the
    separating-axis test on the 4 box axes. Compiled (`_box_kernel`), the operations of
    box_corners and _point_box_dist per pair.
    """
    xa, ya, ha, la, wa, xb, yb, hb, lb, wb = (np.ascontiguousarray(v, np.float64).reshape(-1)
                                              for v in (xa, ya, ha, la, wa, xb, yb, hb, lb, wb))
    out = np.empty(xa.size)
    _box_kernel(xa, ya, ha, la, wa, xb, yb, hb, lb, wb, out)
    return out


@njit
def _corner_gap(sx, sy, sc, ss, sl, sw, ox, oy, oc, os_, ol, ow):
    """Smallest distance from the 4 corners of box o to box s (0 for a corner inside)."""
    best = np.inf
    for c in range(4):
        px = _LX[c] * (0.5 * ol)
        py = _LY[c] * (0.5 * ow)
        rx = (ox + oc * px - os_ * py) - sx
        ry = (oy + os_ * px + oc * py) - sy
        qx = abs(rx * sc + ry * ss) - 0.5 * sl
        qy = abs(-rx * ss + ry * sc) - 0.5 * sw
        gx, gy = max(qx, 0.0), max(qy, 0.0)
        # hypot(g, 0) is |g| (C99), and hypot is at least its larger argument: no call where it cannot matter
        if gx == 0.0:
            d = gy
        elif gy == 0.0:
            d = gx
        elif gx >= best or gy >= best:
            continue
        else:
            d = np.hypot(gx, gy)
        best = min(best, d)
    return best


@njit(inline='always')
def _box_gap(xa, ya, ha, la, wa, xb, yb, hb, lb, wb):
    """Shortest distance between two oriented boxes (see `box_distance`): separating-axis test on the axes ha,
    ha + pi/2, hb, hb + pi/2 (stops at the first that separates), then the corner gaps both ways.

    The cosines and sines of ha and hb serve the axes ha and hb too, and cos / sin of an exact 0 are 1 / 0:
    the values of the one-call-per-term formulation, with fewer calls. An axis whose projected offset exceeds
    `bound` (the half extents with |cos|, |sin| at 1, sizes >= 0; rounding is monotone, so it is >= ra + rb as
    computed) separates without the half extents' cosines and sines."""
    half_pi = np.pi / 2
    ca, sa, cb, sb = np.cos(ha), np.sin(ha), np.cos(hb), np.sin(hb)
    sized = la >= 0 and wa >= 0 and lb >= 0 and wb >= 0
    bound = (la + wa) * 0.5 + (lb + wb) * 0.5
    for ax in range(4):
        ang = ha if ax == 0 else ha + half_pi if ax == 1 else hb if ax == 2 else hb + half_pi
        c, s = (ca, sa) if ax == 0 else (cb, sb) if ax == 2 else (np.cos(ang), np.sin(ang))
        proj = c * (xb - xa) + s * (yb - ya)
        sep = sized and abs(proj) > bound
        if not sep:
            ra = (la * abs(_cos(ang - ha)) + wa * abs(_sin(ang - ha))) * 0.5
            rb = (lb * abs(_cos(ang - hb)) + wb * abs(_sin(ang - hb))) * 0.5
            sep = abs(proj) > ra + rb
        if sep:
            d_ab = _corner_gap(xa, ya, ca, sa, la, wa, xb, yb, cb, sb, lb, wb)
            d_ba = _corner_gap(xb, yb, cb, sb, lb, wb, xa, ya, ca, sa, la, wa)
            return min(d_ab, d_ba)
    return 0.0


@njit(inline='always')
def _cos(v):
    return 1.0 if v == 0.0 else np.cos(v)


@njit(inline='always')
def _sin(v):
    return v if v == 0.0 else np.sin(v)


@njit
def _box_kernel(xa, ya, ha, la, wa, xb, yb, hb, lb, wb, out):
    for i in range(xa.size):
        out[i] = _box_gap(xa[i], ya[i], ha[i], la[i], wa[i], xb[i], yb[i], hb[i], lb[i], wb[i])


# --------------------------------------------------------------------------- features

#: goal type -> 0 follow, 1 change, 2 geometric (ENTER / EXIT: decided by the lane lines), -1 unknown
_KIND = np.full(max(_FOLLOW_TYPES + _CHANGE_TYPES + _GEOMETRIC_TYPES) + 1, -1, np.int64)
_KIND[list(_FOLLOW_TYPES)], _KIND[list(_CHANGE_TYPES)], _KIND[list(_GEOMETRIC_TYPES)] = 0, 1, 2


@dataclass
class Neighbours:
    """Which agents are the front and side agents of each goal row (indices into the frame's agents)."""

    change: np.ndarray  # (m,) change-lane family
    front: np.ndarray  # (m, max_front) int64, nearest ahead first
    front_valid: np.ndarray  # (m, max_front) bool
    front_lon: np.ndarray  # (m, max_front) offset ahead along the agent's heading [m]
    side: np.ndarray  # (m, max_side) int64, nearest centre first
    side_valid: np.ndarray  # (m, max_side) bool
    side_lon: np.ndarray  # (m, max_side) offset along the agent's heading (< 0 behind) [m]
    side_dist: np.ndarray  # (m, max_side) centre-to-centre distance [m]


def neighbours(agents: AgentState, goals, roadmap, cfg: FeatureConfig | None = None) -> Neighbours:
    """Front and side agents of every goal row (the selection step of `profile_inputs`)."""
    change, idx, valid, lon, dist, n_f, n_s = _select(agents, goals, roadmap, cfg or FeatureConfig())
    return Neighbours(change, idx[0, :, :n_f], valid[0, :, :n_f], lon[0, :, :n_f], idx[1, :, :n_s],
                      valid[1, :, :n_s], lon[1, :, :n_s], dist[:, :n_s])


def _select(agents: AgentState, goals, roadmap, cfg: FeatureConfig) -> tuple:
    """The selection as the kernel leaves it: change family (m,), then index, valid, offset along the heading of
    the front (slot 0) and side (slot 1) agents (2, m, k), centre distances of the side agents (m, k), and the
    numbers of front and side slots in use.

    Compiled (`_neighbour_kernel`): the selection runs once per distinct (agent, lane) pair, since several goals
    of an agent share their followed or target lane, over the agents on that lane's line only.
    """
    agent = np.asarray(goals.agent, dtype=np.int64)
    m, n = agent.size, len(agents)
    if m and (agent.min() < 0 or agent.max() >= n):
        raise FeatureError(f'profile_inputs: goals.agent must index the {n} agents, got range '
                           f'{agent.min()}..{agent.max()}')
    goal_lane = np.asarray(goals.lane, dtype=np.int64)
    if goal_lane.shape != (m,) or np.asarray(goals.goal_type).shape != (m,):
        raise FeatureError(f'profile_inputs: goals.lane and goals.goal_type must have shape ({m},)')
    goal_type = np.asarray(goals.goal_type, dtype=np.int64)
    lane = np.asarray(agents.lane, dtype=np.int64)
    x, y = np.asarray(agents.x, np.float64), np.asarray(agents.y, np.float64)
    yaw = np.asarray(agents.yaw, np.float64)
    n_f, n_s = (min(cfg.max_front, MAX_FRONT), min(cfg.max_side, MAX_SIDE)) if cfg.in_view else (0, 0)
    kk = max(n_f, n_s, 1)
    change = np.empty(m, bool)
    idx, valid, lon, dist = np.zeros((2, m, kk), np.int64), np.zeros((2, m, kk), bool), np.empty((2, m, kk)), \
        np.empty((m, kk))
    if _neighbour_kernel(agent, goal_type, goal_lane, change, x, y, np.cos(yaw), np.sin(yaw), lane_lines(roadmap),
                         lane, float(cfg.radius), n_f, n_s, idx, valid, lon, dist):
        unknown = sorted({int(g) for g in goal_type if not (0 <= g < _KIND.size and _KIND[g] >= 0)})
        raise FeatureError(f'profile_inputs: unknown goal_type {unknown}')
    return change, idx, valid, lon, dist, n_f, n_s


@njit(inline='always')
def _before(key, j, other_key, other_j):
    """(key, j) sorts before (other_key, other_j): a smaller key, or the same key and a lower agent index."""
    return key < other_key or (key == other_key and j < other_j)


@njit(inline='always')
def _window(along_m, lo, hi, at, reach):
    """The part [lo, hi) of the sorted `along_m[lo:hi]` with -reach <= along_m - at <= reach (binary searches)."""
    a, b = lo, hi
    while a < b:  # first q with along_m[q] - at >= -reach
        c = (a + b) // 2
        if along_m[c] - at >= -reach:
            b = c
        else:
            a = c + 1
    start, b = a, hi
    while a < b:  # first q with along_m[q] - at > reach
        c = (a + b) // 2
        if along_m[c] - at > reach:
            b = c
        else:
            a = c + 1
    return start, a


@njit
def _spread_order(x, y):
    """(finite, on_x, order): whether every position is finite, whether the axis the agents spread most on is x
    (also with a non-finite position or no agents), and the agents sorted on that axis (stable; agent order if
    not every position is finite)."""
    n = x.size
    finite = True
    for j in range(n):
        if not (np.isfinite(x[j]) and np.isfinite(y[j])):
            finite = False
    on_x = not (finite and n) or x.max() - x.min() >= y.max() - y.min()
    order = np.argsort(x if on_x else y, kind='mergesort') if finite else np.arange(n)
    return finite, on_x, order


@njit
def _line_members(reach, lane, x, y):
    """The agents on each lane's line (lane j on line l: reach[l, j]): members[first[l]:first[l + 1]], sorted along
    the axis the frame spreads most on (`along_m`, their coordinate on it; `along`, every agent's), their x and y
    (gathered for the scans), and whether that order is usable as a window (every position finite; else agent
    order)."""
    n, n_l = lane.size, reach.shape[0]
    window, on_x, order = _spread_order(x, y)
    along = x if on_x else y
    first = np.zeros(n_l + 1, np.int64)
    for j in range(n):
        if 0 <= lane[j] < n_l:
            for line in range(n_l):
                first[line + 1] += reach[line, lane[j]]
    for line in range(n_l):
        first[line + 1] += first[line]
    fill = first[:-1].copy()
    members = np.empty(first[n_l], np.int64)
    for j in order:
        if 0 <= lane[j] < n_l:
            for line in range(n_l):
                if reach[line, lane[j]]:
                    members[fill[line]] = j
                    fill[line] += 1
    xm, ym = x[members], y[members]
    return members, first, along, xm if on_x else ym, xm, ym, window


@njit
def _neighbour_kernel(agent, goal_type, goal_lane, change, x, y, cos_yaw, sin_yaw, reach_l, lane, radius, n_f, n_s,
                      idx, valid, lon, dist):
    """Change-lane family (`change`) and front (slot 0) and side (slot 1) agents of every goal row, in place (see
    `neighbours`); returns True if a row has an unknown goal type (then nothing else is done).

    Family: FOLLOW_* follow, CHANGE_* change, ENTER / EXIT a change if the target lane is not on the agent's
    current lane line (see the module docstring). Front agents: ahead on the followed lane line (goal lane for
    follow, current lane for change); side agents (change family): on the target lane's line, ahead or behind,
    nearest centre first.

    For each distinct (agent, line lane) the candidates (the agents on the line, `_line_members`) are scanned
    once, keeping the k smallest keys (ahead offset along the heading for the front agents, centre distance for
    the side ones); ties go to the lower agent index, as a stable sort, in any scan order. With a window, only
    the members within the radius of the agent along the sorted axis are scanned (a neighbour is within the
    radius on either axis). `near` is decided on the squared distance except within a 1e-9 relative band of the
    radius, where hypot decides. Invalid slots hold agent 0 (its offset and distance are still filled, as the
    gathers of the numpy formulation did).
    """
    m, n, n_l = agent.size, x.size, reach_l.shape[0]
    followed = np.empty(m, np.int64)
    for i in range(m):
        g = goal_type[i]
        kind = _KIND[g] if 0 <= g < _KIND.size else -1
        if kind < 0:
            return True
        al, gl = lane[agent[i]], goal_lane[i]
        same_line = 0 <= al < n_l and 0 <= gl < n_l and reach_l[al, gl]
        change[i] = kind == 1 or (kind == 2 and not same_line)
        followed[i] = al if change[i] else gl
    members, first, along, along_m, xm, ym, window = _line_members(reach_l, lane, x, y)
    r2 = radius * radius
    near_in, near_out = r2 * (1.0 - 1e-9), r2 * (1.0 + 1e-9)
    reach = radius * (1.0 + 1e-6)  # above the largest |dx| (|dy|) of a near pair, rounding included
    # memo of solved (agent, line) rows per kind: the goal row holding the answer, -1 = not yet
    memo = np.full((2, n * n_l), -1, np.int64)
    best_key = np.empty(max(n_f, n_s, 1))
    best_j = np.empty(max(n_f, n_s, 1), np.int64)
    for i in range(m):
        a = agent[i]
        xa, ya, ca, sa = x[a], y[a], cos_yaw[a], sin_yaw[a]
        for kind in range(2):
            k = n_f if kind == 0 else n_s
            if k == 0:
                continue
            line = followed[i] if kind == 0 else goal_lane[i]
            live = (kind == 0 or change[i]) and 0 <= line < n_l
            if not live:
                for s in range(k):
                    idx[kind, i, s] = 0
                    valid[kind, i, s] = False
            else:
                code = a * n_l + line
                src = memo[kind, code]
                if src >= 0:  # solved for an earlier goal row of the same agent and line
                    for s in range(k):
                        idx[kind, i, s] = idx[kind, src, s]
                        valid[kind, i, s] = valid[kind, src, s]
                else:
                    memo[kind, code] = i
                    found = 0
                    lo, hi = first[line], first[line + 1]
                    if window:  # the members within the radius of the agent along the sorted axis
                        lo, hi = _window(along_m, lo, hi, along[a], reach)
                    for q in range(lo, hi):
                        j = members[q]
                        if j == a:
                            continue
                        dx = xm[q] - xa
                        dy = ym[q] - ya
                        d2 = dx * dx + dy * dy
                        if d2 > near_in and not (d2 <= near_out and np.hypot(dx, dy) <= radius):
                            continue
                        if kind == 0:
                            key = dx * ca + dy * sa
                            if not key > 0.0:
                                continue
                        else:
                            key = np.hypot(dx, dy)
                        # insert into the sorted best list (an equal key goes behind the lower agent index)
                        if found < k:
                            found += 1
                        elif not _before(key, j, best_key[k - 1], best_j[k - 1]):
                            continue
                        p = found - 1
                        while p > 0 and _before(key, j, best_key[p - 1], best_j[p - 1]):
                            best_key[p] = best_key[p - 1]
                            best_j[p] = best_j[p - 1]
                            p -= 1
                        best_key[p] = key
                        best_j[p] = j
                    for s in range(k):
                        idx[kind, i, s] = best_j[s] if s < found else 0
                        valid[kind, i, s] = s < found
            # offset along the heading (and, for side agents, centre distance) of the selected agents
            for s in range(k):
                j = idx[kind, i, s]
                dx = x[j] - x[a]
                dy = y[j] - y[a]
                lon[kind, i, s] = dx * cos_yaw[a] + dy * sin_yaw[a]
                if kind == 1:
                    dist[i, s] = np.hypot(dx, dy)
    return False


@njit
def _trend_kernel(agent, x, y, speed, mean_speed, has_mean, window, radius, out):
    """Stream trend (`out[a]` = mean 2-s speed gain of the other agents in view, 1 / 0 someone in view) of every agent
    `a` that some goal row names (`agent`), each computed once; rows of the other agents are left as they are.

    In view: centre within `radius` of the agent's, decided on the squared distance except within a 1e-9 relative
    band of the radius, where hypot decides (as `_neighbour_kernel`); a non-finite distance is not in view. The gain
    of agent j is `speed[j] - mean_speed[j, window]` (0 without histories), skipped if not finite. The candidates
    are the agents within the radius of the agent along the axis the frame spreads most on (binary searches on the
    sorted positions), all agents if a position is not finite; the gains are summed in the sorted order.
    """
    n = x.size
    window_ok, on_x, order = _spread_order(x, y)
    along = x if on_x else y
    along_m = along[order]
    r2 = radius * radius
    near_in, near_out = r2 * (1.0 - 1e-9), r2 * (1.0 + 1e-9)
    reach = radius * (1.0 + 1e-6)
    done = np.zeros(n, np.bool_)
    for i in range(agent.size):
        a = agent[i]
        if done[a]:
            continue
        done[a] = True
        lo, hi = 0, n
        if window_ok:
            lo, hi = _window(along_m, 0, n, along[a], reach)
        total, count = 0.0, 0
        for q in range(lo, hi):
            j = order[q]
            if j == a:
                continue
            dx = x[j] - x[a]
            dy = y[j] - y[a]
            d2 = dx * dx + dy * dy
            if not (d2 <= near_in or (d2 <= near_out and np.hypot(dx, dy) <= radius)):
                continue
            gain = speed[j] - mean_speed[j, window] if has_mean else 0.0
            if not np.isfinite(gain):
                continue
            total += gain
            count += 1
        out[a, 0] = total / count if count else 0.0
        out[a, 1] = 1.0 if count else 0.0


def warm_kernels() -> None:
    """Compile (or load from the cache) the neighbour, box and row kernels on a two-agent problem."""
    box_distance(*([np.zeros(1)] * 3), np.ones(1), np.ones(1), np.full(1, 5.0), *([np.zeros(1)] * 2), np.ones(1),
                 np.ones(1))
    z = np.zeros(2)
    agent = np.array([0, 1], np.int64)
    lane = np.zeros(2, np.int64)
    kk = max(MAX_FRONT, MAX_SIDE)
    _neighbour_kernel(agent, np.full(2, _CHANGE_LEFT), lane, np.ones(2, bool), np.array([0.0, 10.0]), z, np.ones(2),
                      z, np.ones((1, 1), bool), lane, 60.0, MAX_FRONT, MAX_SIDE, np.zeros((2, 2, kk), np.int64),
                      np.zeros((2, 2, kk), bool), np.empty((2, 2, kk)), np.empty((2, kk)))
    f64 = [np.ones(2)] * 7
    trend = np.zeros((2, 2))
    _trend_kernel(agent, np.array([0.0, 10.0]), z, np.ones(2), np.zeros((2, 3)), True, TREND_WINDOW, 60.0, trend)
    _rows_kernel(agent, lane, np.ones(2, bool), np.zeros((2, 2, kk), np.int64), np.zeros((2, 2, kk), bool),
                 np.zeros((2, 2, kk)), np.zeros((2, kk)), MAX_FRONT, MAX_SIDE, *f64, lane, np.zeros((2, 3)), True,
                 trend, -1.0, np.empty((2, N_FEATURES), np.float32), *(np.empty(2, np.int64) for _ in range(3)))


def profile_inputs(agents: AgentState, goals, roadmap, cfg: FeatureConfig | None = None) -> ProfileInputs:
    """Feature rows and expert routing of every goal row; see the module docstring.

    `goals` needs `agent (m,)` (index into `agents`), `goal_type (m,)` and `lane (m,)`
    (target lane index); a `GoalSet` has them. `agents.lane` must be RoadMap lane indices.
    The selection is `_select`'s, the stream trend `_trend_kernel`'s, the rows are written by `_rows_kernel`.
    """
    agent = np.asarray(goals.agent, dtype=np.int64)
    m = agent.size
    if m == 0:
        return empty_inputs(0)
    cfg = cfg or FeatureConfig()
    change, idx, valid, lon, dist, n_f, n_s = _select(agents, goals, roadmap, cfg)
    f64 = [np.ascontiguousarray(getattr(agents, k), np.float64)
           for k in ('x', 'y', 'yaw', 'speed', 'accel', 'length', 'width')]
    has_mean = agents.mean_speed is not None
    mean_speed = np.ascontiguousarray(agents.mean_speed, np.float64) if has_mean else \
        np.zeros((1, len(MEAN_SPEED_WINDOWS)))
    trend = np.zeros((len(agents), 2))  # without `in_view`: no one in view
    if cfg.in_view:
        _trend_kernel(agent, f64[0], f64[1], f64[3], mean_speed, has_mean, TREND_WINDOW, float(cfg.radius), trend)
    x = np.empty((m, N_FEATURES), np.float32)
    expert, n_front, n_side = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
    _rows_kernel(agent, np.asarray(goals.goal_type, np.int64), change, idx, valid, lon, dist, n_f, n_s, *f64,
                 np.asarray(agents.cls, np.int64), mean_speed, has_mean, trend, float(cfg.min_front_gap), x, expert,
                 n_front, n_side)
    return ProfileInputs(x, expert, change, n_front, n_side)


@njit(inline='always')
def _class_code(c):
    """`layout.class_code` of one ObjectClass."""
    return np.float64(c) if 1 <= c <= 3 else 2.0


@njit
def _rows_kernel(agent, goal_type, change, idx, valid, lon, dist, n_f, n_s, x, y, yaw, speed, accel, length, width,
                 cls, mean_speed, has_mean, trend, min_front_gap, out, expert, n_front, n_side):
    """Feature rows (`out`, float32), routing and counts of every goal row, from the selection of `_select` and
    the agents' stream trend (`trend`, `_trend_kernel`).

    Ego block; front blocks in the selection's order, except that a "leader" overlapping the agent (gap below
    `min_front_gap`) is a ghost or mis-sized track the experts never saw (0.05 % of the training samples): it is
    dropped and the ones behind it move up; side blocks with the box distance (computed once per agent and side
    agent when consecutive rows of an agent share it). Absent blocks are zeros.

    Which neighbouring side: the side agents are in the goal's target lane, left of the agent's lane for a change
    to the left, right of it for a change to the right (the lane graph's answer: near an agent straddling a line,
    the sign of the geometric offset is noise); an ENTER / EXIT routed to the change family takes the side of the
    agent's offset across the heading (y is to the left).
    """
    m = agent.size
    last_a = -1
    last_j = np.full(MAX_SIDE, -1, np.int64)
    last_bd = np.zeros(MAX_SIDE)
    for i in range(m):
        a = agent[i]
        row = out[i]
        row[:] = 0.0
        row[0], row[1], row[2] = speed[a], accel[a], _class_code(cls[a])
        if has_mean:
            for w in range(N_EGO - 3):
                row[3 + w] = speed[a] - mean_speed[a, w]
        k = 0
        for s in range(n_f):
            if not valid[0, i, s]:
                continue
            j = idx[0, i, s]
            gap = lon[0, i, s] - 0.5 * (length[a] + length[j])
            if gap < min_front_gap:
                continue
            c = FRONT_START + k * N_FRONT
            row[c], row[c + 1], row[c + 2], row[c + 3] = speed[j], accel[j], _class_code(cls[j]), gap
            k += 1
        n_front[i] = k
        k = 0
        if a != last_a:
            last_a = a
            last_j[:] = -1
        sin_a, cos_a = np.sin(yaw[a]), np.cos(yaw[a])
        for s in range(n_s):
            if not valid[1, i, s]:
                continue
            j = idx[1, i, s]
            if last_j[s] != j:
                last_j[s] = j
                last_bd[s] = _box_gap(x[a], y[a], yaw[a], length[a], width[a], x[j], y[j], yaw[j], length[j],
                                      width[j])
            if goal_type[i] == _CHANGE_LEFT:
                left = 1.0
            elif goal_type[i] == _CHANGE_RIGHT:
                left = -1.0
            else:
                across = -(x[j] - x[a]) * sin_a + (y[j] - y[a]) * cos_a
                left = 1.0 if across >= 0 else -1.0
            c = SIDE_START + s * N_SIDE
            row[c] = 1.0 if lon[1, i, s] >= 0 else -1.0
            row[c + 1], row[c + 2], row[c + 3], row[c + 4] = dist[i, s], last_bd[s], speed[j], accel[j]
            row[c + 5], row[c + 6] = _class_code(cls[j]), left
            k += 1
        n_side[i] = k if change[i] else 0
        row[TREND_START], row[TREND_START + 1] = trend[a, 0], trend[a, 1]
        f = n_front[i]
        expert[i] = N_FOLLOW + (MAX_SIDE + 1) * f + n_side[i] if change[i] else f


_CHANGE_LEFT, _CHANGE_RIGHT = int(GoalType.CHANGE_LEFT), int(GoalType.CHANGE_RIGHT)
