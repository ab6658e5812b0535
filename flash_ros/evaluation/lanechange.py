"""Where Flash's error on lane changes comes from: the goal posterior, the lateral or the longitudinal profile.

Used by `benchmarks/analyse_lane_changes.py` (docs/evaluation.md, "Lane changes"). The windows are the
evaluator's change-lane stratum (`protocol.behaviour_labels`: the label lane at t differs from the one at
t-4 s or t+4 s), scored by the evaluator itself (`evaluate_scenes` with `select` and `tap`); this module
adds, per window:

- **the manoeuvre** (`change_rows`): the lane the vehicle heads for (the next label lane if it changes
  within 4 s, else the lane it is in, having changed within the last 4 s), the frame of the line crossing
  (the first frame with the new Lane_ID, the front centre across, as NGSIM assigns Lane_ID) and its
  direction;
- **the oracle goal** (`oracle_goal`): the goal the vehicle actually took: its route ends in the target
  lane (goal ids name the destination lane, `goals.goal_id`; on US-101 lanes 6-8 count as one, as the
  label does), and its type is the manoeuvre's: before the crossing a change (CHANGE_LEFT / CHANGE_RIGHT,
  else ENTER / EXIT into that lane, else a follow route merging into it), after it FOLLOW_LANE (the same
  goal id: a goal keeps its id when the agent's lane flips under it). FOLLOW_OFFSET is never the oracle;
- **the error along and across the true path** (`path_components`): the error at each horizon projected
  on the direction of the true future path there, and on its left normal, so along^2 + across^2 = the
  squared error;
- **recognition** (`recognition`): the posterior of the oracle goal at prediction times around each line
  crossing, each from an empty posterior 3 s before (the protocol's runs).

Budget of the most likely trajectory's mean squared error at a horizon, over the windows with an oracle:
MSE(most likely) = [MSE(most likely) - MSE(oracle)] (what the posterior costs) + across(oracle)^2 (what the
lateral profile and the path cost) + along(oracle)^2 (what the longitudinal profile costs).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from flash_ros.data import protocol as P
from flash_ros.frame import Frame, GoalType

#: Frame period [s].
FRAME_DT = 0.1
#: Scored points either side of a point whose chord gives the true path's direction there (0.4 s each way).
CHORD_SPAN = 2
#: A chord shorter than this [m] (a vehicle at a standstill) gives no direction: the heading at t is used.
MIN_CHORD = 0.5
#: Oracle ranks by goal type before and after the crossing (lower first); FOLLOW_OFFSET is never the oracle.
_RANK_AHEAD = {GoalType.CHANGE_LEFT: 0, GoalType.CHANGE_RIGHT: 0, GoalType.ENTER: 1, GoalType.EXIT: 1,
               GoalType.FOLLOW_LANE: 2}
_RANK_CROSSED = {GoalType.FOLLOW_LANE: 0, GoalType.ENTER: 1, GoalType.EXIT: 1, GoalType.CHANGE_LEFT: 2,
                 GoalType.CHANGE_RIGHT: 2}


class LaneChangeError(ValueError):
    """Inputs of the lane-change analysis are inconsistent; the message says which and where."""


@dataclass
class ChangeRows:
    """The manoeuvre of every truth row (the evaluator's `Scene.rows` order).

    `target`: the label lane (`protocol.label_lane`) the row heads for; `source`: the one it leaves (for a
    row after its crossing, the lane before it); `crossing`: the frame of the crossing the row's label comes
    from, -1 for a follow-lane row; `crossed`: that crossing is at or before the row's frame; `direction`:
    +1 to the left (NGSIM numbers lanes from the left), -1 to the right, 0 none.
    """

    change: np.ndarray
    target: np.ndarray
    source: np.ndarray
    crossing: np.ndarray
    crossed: np.ndarray
    direction: np.ndarray

    def tau(self, frames: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Time of rows `index` at `frames` relative to their crossing [s] (NaN for follow-lane rows)."""
        c = self.crossing[index]
        return np.where(c >= 0, (np.asarray(frames) - c) * FRAME_DT, np.nan)


def change_rows(rows: np.ndarray, site: str) -> ChangeRows:
    """`ChangeRows` of truth rows sorted by (period, vehicle, frame) with NGSIM lane numbers."""
    before, now, after = P.label_lanes(rows, site)
    n = rows.size
    change = (before != now) | (after != now)
    track = P.track_index(rows)
    # runs of one label lane within a track: first and last row of each row's run
    new_run = np.r_[True, (track[1:] != track[:-1]) | (now[1:] != now[:-1])] if n else np.zeros(0, bool)
    run = np.cumsum(new_run) - 1
    first_of = np.flatnonzero(new_run)
    last_of = np.r_[first_of[1:] - 1, n - 1] if n else np.zeros(0, np.int64)
    first, last = first_of[run], last_of[run]
    ahead = after != now
    behind = change & ~ahead
    target, source = now.copy(), now.copy()
    crossing = np.full(n, -1, np.int64)
    frame = rows['frame'].astype(np.int64)
    nxt = np.minimum(last + 1, max(n - 1, 0))
    target[ahead] = now[nxt[ahead]]  # the next lane: the manoeuvre under way (a second change is another one)
    crossing[ahead] = frame[nxt[ahead]]
    prv = np.maximum(first - 1, 0)
    source[behind] = now[prv[behind]]
    crossing[behind] = frame[first[behind]]
    direction = np.sign(source - target).astype(np.int64)
    return ChangeRows(change=change, target=target, source=source, crossing=crossing, crossed=behind,
                      direction=direction)


def goal_lanes(goal_id: np.ndarray, numbers: np.ndarray, site: str) -> np.ndarray:
    """Label lane of the lane each goal's route ends in (`goal_id >> 2` is its graph index), -1 if none (the
    CV goal, padding)."""
    gid = np.asarray(goal_id, np.int64)
    lane = gid >> 2
    ok = (gid >= 0) & (lane < len(numbers))
    out = np.full(gid.shape, -1, np.int64)
    out[ok] = P.label_lane(np.asarray(numbers)[lane[ok]], site)
    return out


def oracle_goal(goal_lane: np.ndarray, goal_type: np.ndarray, goal_valid: np.ndarray, *, target: np.ndarray,
                crossed: np.ndarray) -> np.ndarray:
    """Column (n,) of the goal the vehicle took, -1 where none of its goals is it.

    `goal_lane`, `goal_type`, `goal_valid` (n, G) as `mixture_arrays` orders them (`goal_lanes` of the ids);
    `target` (n,) the label lane the vehicle heads for; `crossed` (n,) its crossing is behind it. Among the
    goals whose route ends in the target lane the type ranks (`_RANK_AHEAD` / `_RANK_CROSSED`) decide, then
    the lower goal id.
    """
    goal_lane, goal_type, goal_valid = (np.asarray(a) for a in (goal_lane, goal_type, goal_valid))
    if not (goal_lane.shape == goal_type.shape == goal_valid.shape) or goal_lane.ndim != 2:
        raise LaneChangeError(f'oracle_goal: goal_lane, goal_type, goal_valid must be (n, G) alike, got '
                              f'{goal_lane.shape}, {goal_type.shape}, {goal_valid.shape}')
    n = goal_lane.shape[0]
    target, crossed = np.asarray(target).reshape(-1), np.asarray(crossed, bool).reshape(-1)
    if target.size != n or crossed.size != n:
        raise LaneChangeError(f'oracle_goal: {n} windows but {target.size} targets and {crossed.size} crossed flags')
    big = 99
    rank = np.full(goal_lane.shape, big, np.int64)
    for table, rows in ((_RANK_AHEAD, ~crossed), (_RANK_CROSSED, crossed)):
        for gtype, r in table.items():
            rank[rows[:, None] & (goal_type == int(gtype))] = r
    ok = goal_valid & (goal_lane == target[:, None]) & (goal_lane >= 0)
    rank = np.where(ok, rank, big)
    col = np.argmin(rank, axis=1) if goal_lane.shape[1] else np.zeros(n, np.int64)
    found = rank[np.arange(n), col] < big if goal_lane.shape[1] else np.zeros(n, bool)
    return np.where(found, col, -1)


def path_directions(true: np.ndarray, valid: np.ndarray, start: np.ndarray, heading: np.ndarray, *,
                    span: int = CHORD_SPAN, min_chord: float = MIN_CHORD) -> np.ndarray:
    """Unit direction (n, 25, 2) of the true future path at each scored point.

    The chord from the point `span` before (the start position before the first) to the point `span`
    after, both clipped to the points that exist (at the last points the chord is one-sided: its direction
    is the path's up to 0.2 s x span earlier, a few mrad on a highway); a chord shorter than `min_chord` m
    (a stop) and a missing point take the direction of `heading` (the yaw at t).
    """
    true, valid = np.asarray(true, np.float64), np.asarray(valid, bool)
    n = true.shape[0]
    if true.shape != (n, 25, 2) or valid.shape != (n, 25) or np.shape(start) != (n, 2) or np.shape(heading) != (n,):
        raise LaneChangeError(f'path_directions: true (n, 25, 2), valid (n, 25), start (n, 2), heading (n,) '
                              f'expected, got {true.shape}, {valid.shape}, {np.shape(start)}, {np.shape(heading)}')
    pts = np.concatenate([np.asarray(start, np.float64)[:, None], true], axis=1)  # (n, 26, 2): 0 = t
    ok = np.concatenate([np.ones((n, 1), bool), valid], axis=1)
    last = np.where(ok.any(axis=1), ok.shape[1] - 1 - np.argmax(ok[:, ::-1], axis=1), 0)  # futures end early only
    k = np.arange(1, 26)
    lo = np.maximum(k[None, :] - span, 0)
    hi = np.minimum(k[None, :] + span, last[:, None])
    rows = np.arange(n)[:, None]
    chord = pts[rows, hi] - pts[rows, lo]
    norm = np.hypot(chord[..., 0], chord[..., 1])
    fallback = np.stack([np.cos(heading), np.sin(heading)], axis=-1)[:, None, :]
    use = (norm >= min_chord) & valid & (hi > lo)
    with np.errstate(invalid='ignore', divide='ignore'):
        unit = chord / norm[..., None]
    return np.where(use[..., None], unit, fallback)


def path_components(pred: np.ndarray, true: np.ndarray, valid: np.ndarray, start: np.ndarray,
                    heading: np.ndarray, *, span: int = CHORD_SPAN,
                    min_chord: float = MIN_CHORD) -> tuple[np.ndarray, np.ndarray]:
    """Signed error (n, 5) along and across the true path at 1..5 s (NaN where not reached or not predicted).

    along > 0: the prediction is ahead of the truth; across > 0: it is left of the truth (the true path's
    left normal). along^2 + across^2 is the squared error.
    """
    u = path_directions(true, valid, start, heading, span=span, min_chord=min_chord)
    pred = np.asarray(pred, np.float64)
    if pred.shape != u.shape:
        raise LaneChangeError(f'path_components: pred must be {u.shape} as the truth, got {pred.shape}')
    d = pred - np.asarray(true, np.float64)
    h = P.HORIZON_INDEX
    d, u = d[:, h], u[:, h]
    ok = np.asarray(valid, bool)[:, h] & np.isfinite(d).all(axis=-1)
    along = d[..., 0] * u[..., 0] + d[..., 1] * u[..., 1]
    across = -d[..., 0] * u[..., 1] + d[..., 1] * u[..., 0]
    return np.where(ok, along, np.nan), np.where(ok, across, np.nan)


# --------------------------------------------------------------------------- collecting the predictions

@dataclass
class Taken:
    """What `Collector` keeps of each window (rows of the windows of one scene, or of all, concatenated)."""

    ml: dict[str, np.ndarray]  # method -> (n, 25, 2) most likely trajectory (NaN: not predicted)
    oracle: np.ndarray  # (n, 25, 2) Flash's trajectory of the oracle goal (NaN: no oracle)
    p_oracle: np.ndarray  # (n,) its posterior
    ml_type: np.ndarray  # (n,) goal type of Flash's most likely goal (-1: none)
    oracle_type: np.ndarray  # (n,) goal type of the oracle goal (-1: none)
    ml_is_oracle: np.ndarray  # (n,) bool

    @staticmethod
    def empty(n: int, methods=()) -> Taken:
        nan = np.full((n, 25, 2), np.nan)
        return Taken(ml={m: nan.copy() for m in methods}, oracle=nan, p_oracle=np.full(n, np.nan),
                     ml_type=np.full(n, -1, np.int64), oracle_type=np.full(n, -1, np.int64),
                     ml_is_oracle=np.zeros(n, bool))

    @staticmethod
    def concat(parts: list[Taken]) -> Taken:
        methods = sorted({m for p in parts for m in p.ml})
        n = [p.oracle.shape[0] for p in parts]
        ml = {m: np.concatenate([p.ml.get(m, np.full((k, 25, 2), np.nan)) for p, k in zip(parts, n, strict=True)])
              for m in methods}
        return Taken(ml=ml, **{f: np.concatenate([getattr(p, f) for p in parts])
                               for f in ('oracle', 'p_oracle', 'ml_type', 'oracle_type', 'ml_is_oracle')})


class Collector:
    """`evaluate_scenes` tap: per window, each method's most likely trajectory and Flash's oracle goal.

    Flash's goals are read against `roadmap(site)` (default: the site's bundled map, the one the default
    factory predicts on), whose lane numbers name the goals' destinations. After the evaluation, `taken(ev)`
    gives the windows of every scene of it, concatenated as the evaluation's scores are.
    """

    def __init__(self, *, roadmap=None):
        self._roadmap = roadmap
        self._maps: dict[str, object] = {}
        self.parts: dict[int, Taken] = {}
        self.contexts: dict[int, ChangeRows] = {}

    def roadmap(self, site: str):
        if site not in self._maps:
            if self._roadmap is not None:
                self._maps[site] = self._roadmap(site) if callable(self._roadmap) else self._roadmap
            else:
                from flash_ros.map.roadmap import RoadMap
                self._maps[site] = RoadMap.for_site(site)
        return self._maps[site]

    def context(self, index: int, scene) -> ChangeRows:
        if index not in self.contexts:
            self.contexts[index] = change_rows(scene.rows, scene.site)
        return self.contexts[index]

    def __call__(self, index: int, scene, wins, method: str, sel: np.ndarray, out) -> None:
        from flash_ros.evaluation.evaluator import mixture_arrays
        t = self.parts.setdefault(index, Taken.empty(len(wins)))
        if t.oracle.shape[0] != len(wins):
            raise LaneChangeError(f'Collector: scene {index} ({scene.name}) has {len(wins)} windows now and had '
                                  f'{t.oracle.shape[0]} before')
        pred, prob, _, goal_valid, goal_type, goal_id = mixture_arrays(out.table, wins.vehicle[sel], with_ids=True)
        n = sel.size
        ml = np.argmax(np.where(goal_valid, prob, -np.inf), axis=1) if pred.shape[1] else np.zeros(n, np.int64)
        has = goal_valid.any(axis=1)
        store = t.ml.setdefault(method, np.full((len(wins), 25, 2), np.nan))
        store[sel[has]] = pred[np.flatnonzero(has), ml[has]]
        if method != 'flash':
            return
        ctx = self.context(index, scene)
        r = wins.row[sel]
        lanes = goal_lanes(goal_id, self.roadmap(scene.site).numbers, scene.site)
        col = oracle_goal(lanes, goal_type, goal_valid, target=ctx.target[r], crossed=ctx.crossed[r])
        hit = col >= 0
        i = np.flatnonzero(hit)
        t.oracle[sel[hit]] = pred[i, col[hit]]
        t.p_oracle[sel[hit]] = prob[i, col[hit]]
        t.oracle_type[sel[hit]] = goal_type[i, col[hit]]
        t.ml_type[sel[has]] = goal_type[np.flatnonzero(has), ml[has]]
        t.ml_is_oracle[sel] = hit & has & (ml == col)

    def taken(self, evaluation) -> Taken:
        """The windows of every scene of `evaluation`, in its order (NaN / -1 where nothing was tapped)."""
        parts = []
        for i, w in enumerate(evaluation.windows):
            part = self.parts.get(i, Taken.empty(len(w)))
            if part.oracle.shape[0] != len(w):
                raise LaneChangeError(f'Collector.taken: scene {i} has {len(w)} windows, {part.oracle.shape[0]} tapped')
            parts.append(part)
        return Taken.concat(parts) if parts else Taken.empty(0)


# --------------------------------------------------------------------------- change-profile experiments

#: What `RoutedModel` gives the change family's rows: the shipped routing, the change expert of the same side
#: agents without front agents, the context-free follow expert, constant velocity.
CHANGE_PROFILES = ('expert', 'change_f0', 'follow_f0', 'cv')


class RoutedModel:
    """A profile model whose change-family rows (CHANGE_LEFT / CHANGE_RIGHT, and ENTER / EXIT routed as
    changes) take another profile: an experiment of the lane-change analysis, not the node's routing.

    `change`: one of CHANGE_PROFILES. 'change_f0' drops the front agents (the lane the change leaves) and
    keeps the side agents; 'follow_f0' is the context-free follow expert (no speed level, no neighbour);
    'cv' the constant-velocity profile with its fitted variance. Follow rows are untouched.
    """

    def __init__(self, model, *, change: str):
        if change not in CHANGE_PROFILES:
            raise LaneChangeError(f'RoutedModel: change must be one of {", ".join(CHANGE_PROFILES)}, got {change!r}')
        self.model, self.change = model, change
        self.baselines = model.baselines

    def predict(self, inputs):
        import dataclasses

        from flash_ros.profiles.experts import cv_profile
        from flash_ros.profiles.layout import expert_index
        change = np.asarray(inputs.change, bool)
        if self.change == 'expert' or not change.any():
            return self.model.predict(inputs)
        if self.change == 'cv':
            mean, var = self.model.predict(inputs)
            cv_mean, cv_var = cv_profile(inputs.speed[change], self.baselines)
            mean, var = mean.copy(), var.copy()
            mean[change], var[change] = cv_mean, cv_var
            return mean, var
        expert = np.asarray(inputs.expert).copy()
        if self.change == 'change_f0':
            expert[change] = expert_index(np.ones(int(change.sum()), bool), 0, np.asarray(inputs.n_side)[change])
        else:  # follow_f0
            expert[change] = expert_index(np.zeros(int(change.sum()), bool), 0, 0)
        return self.model.predict(dataclasses.replace(inputs, expert=expert))


# --------------------------------------------------------------------------- recognition over time

@dataclass
class Event:
    """One line crossing: the vehicle, the frame of its first row in the new lane, and the lanes."""

    vehicle: int
    crossing: int
    source: int
    target: int


def events_of(scene, wins, ctx: ChangeRows) -> list[Event]:
    """The distinct crossings behind the windows `wins` of `scene` (ordered by vehicle, then frame)."""
    r = wins.row
    keys = sorted({(int(wins.vehicle[i]), int(ctx.crossing[r[i]]), int(ctx.source[r[i]]), int(ctx.target[r[i]]))
                   for i in range(len(wins)) if ctx.crossing[r[i]] >= 0})
    return [Event(*k) for k in keys]


def recognition(scene, events: list[Event], ctx: ChangeRows, cfg, *, taus: np.ndarray, isolate: bool,
                roadmap=None, model=None) -> np.ndarray:
    """Posterior (len(events), len(taus)) of each event's oracle goal at crossing + tau, NaN where unknown.

    Each prediction time T starts from an empty posterior at T - 3 s, as the protocol's runs do: a
    predictor of `cfg` (site = the scene's; no neighbours with `isolate`, as `evaluate --isolate`) is reset
    and stepped over frames T-30 .. T holding the vehicle and every vehicle within `features.radius` + 50 m
    of it at any of the event's frames (no other one can be its neighbour). Unknown: the track lacks frame
    T-30 or T, or the vehicle is at T in neither of the event's lanes, or no goal of it is the oracle.
    """
    from flash_ros.evaluation.closeup import members_near
    from flash_ros.evaluation.evaluator import mixture_arrays
    from flash_ros.predictor import Predictor
    c = copy.deepcopy(cfg)
    c.site = scene.site
    c.method = 'flash'
    if isolate:
        c.features.in_view = False
    pred = Predictor(c, roadmap=roadmap, model=model)
    taus = np.asarray(taus, np.float64)
    steps = np.rint(taus / FRAME_DT).astype(np.int64)
    out = np.full((len(events), taus.size), np.nan)
    rows = scene.rows
    lane = P.label_lane(rows['lane'], scene.site)
    pos_of = {int(f): i for i, f in enumerate(scene.frame_no)}
    for e, ev in enumerate(events):
        mine = np.flatnonzero(rows['vehicle'] == ev.vehicle)
        frames_of = {int(rows['frame'][i]): int(i) for i in mine}
        lo = ev.crossing + int(steps.min()) - P.HISTORY
        hi = ev.crossing + int(steps.max())
        span = [scene.frames[pos_of[f]] for f in range(lo, hi + 1) if f in pos_of]
        members = members_near(span, ev.vehicle, c.features.radius + 50.0, isolate)
        for k, s in enumerate(steps):
            t = ev.crossing + int(s)
            if t not in frames_of or t - P.HISTORY not in frames_of or t not in pos_of or t - P.HISTORY not in pos_of:
                continue
            at = lane[frames_of[t]]
            if at not in (ev.source, ev.target):
                continue
            pred.reset()
            res = None
            for p in range(pos_of[t - P.HISTORY], pos_of[t] + 1):
                fr = scene.frames[p]
                res = pred.step(Frame(fr.stamp, fr.objects[np.isin(fr.objects['id'], members)], fr.frame_id))
            _, prob, _, goal_valid, goal_type, goal_id = mixture_arrays(res.table, np.array([ev.vehicle]),
                                                                         with_ids=True)
            lanes = goal_lanes(goal_id, pred.roadmap.numbers, scene.site)
            col = oracle_goal(lanes, goal_type, goal_valid, target=np.array([ev.target]),
                              crossed=np.array([at == ev.target]))
            if col[0] >= 0:
                out[e, k] = prob[0, col[0]]
    return out


def first_above(taus: np.ndarray, curve: np.ndarray, *, level: float = 0.5) -> float:
    """The first tau where `curve` (NaN = unknown) exceeds `level`, linearly interpolated from the point
    before; NaN if it never does."""
    taus, curve = np.asarray(taus, np.float64), np.asarray(curve, np.float64)
    ok = np.isfinite(curve)
    taus, curve = taus[ok], curve[ok]
    above = np.flatnonzero(curve > level)
    if above.size == 0:
        return float('nan')
    i = int(above[0])
    if i == 0:
        return float(taus[0])
    a, b = curve[i - 1], curve[i]
    return float(taus[i - 1] + (level - a) / (b - a) * (taus[i] - taus[i - 1]))
