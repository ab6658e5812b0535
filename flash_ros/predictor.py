"""The Predictor: one call per frame turns tracked objects into weighted trajectories.

Both the ROS node and the offline evaluator call only `Predictor(cfg).step(frame)`, so
what is evaluated is what runs. `cfg.method` selects:
- 'flash': goals from the lane graph (goals.py), motion profiles from the experts
  (features.py, experts.py), pure pursuit (trajectory.py), Bayesian goal inference
  (inference.py);
- 'cv': constant velocity along the heading, one goal with probability 1;
- 'da': decaying acceleration along the heading (experts.da_profile), one goal.
In 'flash' mode an agent off the map (no lane, hence no goal) gets the CV prediction
with goal id `CV_GOAL_ID`; `last_fallback` counts them per frame, and `last_heading_off` those of them
that stand on a lane whose direction their heading contradicts (roadmap.lane_at's heading gate).
Positions are handled in the map's local frame (`roadmap.origin` subtracted on input, float64, added
back on output), so maps in UTM-sized coordinates lose no precision inside the core.

State kept between frames, all in flat arrays sorted by id / pair key (no per-agent
Python objects): each agent's last 2 s of positions (speed and acceleration come from
a causal fit of it, history.py), and per (agent, goal) pair its posterior and the
first seconds of its last trajectory, against which the next observation is scored at
the actual elapsed time. Agents unseen for `cfg.drop_after` are forgotten; time going
backwards or a gap over `cfg.max_gap` resets everything (`last_reset` says why).

Bad input (docs/node.md, "Gates"): every frame first goes through `gates.admit` (rejected rows are
counted by reason in `last_gates`; their ids keep their old state, as if the row were absent); an
admitted row whose motion from the agent's history is impossible starts a fresh track for its id
(`gates.implausible_motion`, counted); after inference a pair with any non-finite number is
dropped (`last_dropped`) and an agent left with no pair gets the CV fallback (`last_guarded`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flash_ros import gates
from flash_ros.config import PredictorConfig
from flash_ros.frame import OBJECT_DTYPE, PREDICTION_DTYPE, AgentState, Frame, GoalType, Predictions, empty_objects
from flash_ros.jit import njit
from flash_ros.motion import history, inference, trajectory
from flash_ros.motion.trajectory import Trajectories, finite_rows, rollout, straight_rollout, time_grid

#: Goal id of the single baseline goal (CV/DA, and the Flash fallback off the map).
CV_GOAL_ID = np.uint32(0xFFFFFFFF)


class PredictorError(ValueError):
    """The predictor was given an unusable frame or configuration."""


@dataclass
class _Pairs:
    """Per (agent, goal) state, sorted by key; trajectory columns are the first `keep` steps."""

    keys: np.ndarray  # uint64
    prob: np.ndarray
    stamp: np.ndarray  # time of the frame the trajectory was predicted from
    x: np.ndarray  # (k, keep)
    y: np.ndarray
    yaw: np.ndarray  # body heading; the course (velocity direction) is yaw + arctan(tan_slip)
    tan_slip: np.ndarray

    FIELDS = ('keys', 'prob', 'stamp', 'x', 'y', 'yaw', 'tan_slip')

    @staticmethod
    def empty(keep: int) -> _Pairs:
        z = np.zeros((0, keep))
        return _Pairs(np.zeros(0, np.uint64), np.zeros(0), np.zeros(0), z, z, z, z)

    def take(self, index) -> _Pairs:
        return _Pairs(*(getattr(self, k)[index] for k in _Pairs.FIELDS))


@dataclass
class _Agents:
    """Per agent state, sorted by id."""

    ids: np.ndarray  # uint32
    last_seen: np.ndarray
    ht: np.ndarray  # (n, HISTORY_LEN) sample times, NaN = none; last column newest
    hx: np.ndarray
    hy: np.ndarray

    @staticmethod
    def empty() -> _Agents:
        z = np.zeros((0, history.HISTORY_LEN))
        return _Agents(np.zeros(0, np.uint32), np.zeros(0), z, z, z)

    def take(self, index) -> _Agents:
        return _Agents(self.ids[index], self.last_seen[index], self.ht[index], self.hx[index], self.hy[index])


@njit
def _fill_table(table, ids, goals, types, prob, t_out, i0, wa, wb, regular, ox, oy, x, y, yaw, speed, cxx, cxy, cyy):
    """Write the PREDICTION_DTYPE rows of every pair at the output times (float32 / float64 fields as declared):
    a copy of step i0[c] where the output times are on the trajectory steps, else (1 - w) a + w b of steps i0, i0+1;
    x and y shifted back from the map's local frame. The pair's own fields are read once per pair (~12% faster
    than per row)."""
    m, k = ids.size, t_out.size
    for p in range(m):
        id_p, goal_p, type_p, prob_p = ids[p], goals[p], types[p], prob[p]
        for c in range(k):
            row = table[p * k + c]
            row.id = id_p
            row.goal = goal_p
            row.goal_type = type_p
            row.probability = prob_p
            row.t = t_out[c]
            j = i0[c]
            if regular:
                row.x = x[p, j] + ox
                row.y = y[p, j] + oy
                row.yaw = yaw[p, j]
                row.speed = speed[p, j]
                row.cov_xx = cxx[p, j]
                row.cov_xy = cxy[p, j]
                row.cov_yy = cyy[p, j]
            else:
                a, b = wa[c], wb[c]
                row.x = (a * x[p, j] + b * x[p, j + 1]) + ox
                row.y = (a * y[p, j] + b * y[p, j + 1]) + oy
                row.yaw = a * yaw[p, j] + b * yaw[p, j + 1]
                row.speed = a * speed[p, j] + b * speed[p, j + 1]
                row.cov_xx = a * cxx[p, j] + b * cxx[p, j + 1]
                row.cov_xy = a * cxy[p, j] + b * cxy[p, j + 1]
                row.cov_yy = a * cyy[p, j] + b * cyy[p, j + 1]


@njit
def _join_histories(a_ids, a_ht, a_hx, a_hy, ids, x, y, stamp, ht, hx, hy, src, in_frame):
    """The frame's rows (ids, x, y; ids sorted, unique) joined to the stored histories (a_ids sorted): row i of
    ht, hx, hy is the stored history of ids[i] shifted by one sample (the oldest leaves; a repeated stamp
    replaces the newest instead), or NaN for a new id, with (stamp, x[i], y[i]) as the newest sample.
    src[i]: the stored row or -1; in_frame[j]: stored agent j is in the frame. Returns the ids seen before."""
    n, k = ht.shape
    m = a_ids.size
    seen = 0
    for i in range(n):
        j = np.searchsorted(a_ids, ids[i]) if m else 0
        if j < m and a_ids[j] == ids[i]:
            src[i] = j
            in_frame[j] = True
            seen += 1
            lo = 0 if a_ht[j, k - 1] == stamp else 1
            for c in range(k - 1):
                ht[i, c], hx[i, c], hy[i, c] = a_ht[j, c + lo], a_hx[j, c + lo], a_hy[j, c + lo]
        else:
            src[i] = -1
            for c in range(k - 1):
                ht[i, c] = hx[i, c] = hy[i, c] = np.nan
        ht[i, k - 1], hx[i, k - 1], hy[i, k - 1] = stamp, x[i], y[i]
    return seen


@njit
def _merge_agents(a_ids, a_last, a_ht, a_hx, a_hy, in_frame, ids, stamp, ht, hx, hy):
    """The agent table (ids, last_seen, ht, hx, hy) in id order: the frame's agents (ids sorted, seen at
    `stamp`, histories ht, hx, hy) and the stored agents not in the frame (a_*, sorted; in_frame marks the
    others)."""
    n, k = ht.shape
    keep = 0
    for j in range(a_ids.size):
        if not in_frame[j]:
            keep += 1
    total = n + keep
    o_ids = np.empty(total, a_ids.dtype)
    o_last = np.empty(total)
    o_ht, o_hx, o_hy = np.empty((total, k)), np.empty((total, k)), np.empty((total, k))
    i = j = 0
    for r in range(total):
        while j < a_ids.size and in_frame[j]:
            j += 1
        if j < a_ids.size and (i == n or a_ids[j] < ids[i]):
            o_ids[r], o_last[r] = a_ids[j], a_last[j]
            o_ht[r], o_hx[r], o_hy[r] = a_ht[j], a_hx[j], a_hy[j]
            j += 1
        else:
            o_ids[r], o_last[r] = ids[i], stamp
            o_ht[r], o_hx[r], o_hy[r] = ht[i], hx[i], hy[i]
            i += 1
    return o_ids, o_last, o_ht, o_hx, o_hy


@njit
def _keep_pairs(o_keys, o_prob, o_stamp, o_x, o_y, o_yaw, o_slip, ids, keys, prob, renew, stamp, x, y, yaw, slip):
    """The pair table after a step (keys, prob, stamp, x, y, yaw, tan_slip; the first `keep` = o_x.shape[1]
    trajectory columns), merged in key order: this frame's pairs (keys sorted; the new trajectory where `renew`,
    else the stored pair's of the same key, which exists) and the stored pairs of agents not among `ids`."""
    keep = o_x.shape[1]
    n_old, m = o_keys.size, keys.size
    ascending = True
    for i in range(1, ids.size):
        if ids[i] < ids[i - 1]:
            ascending = False
    stay = np.zeros(n_old, np.bool_)  # stored pairs of agents absent from the frame
    n_stay = 0
    for j in range(n_old):
        agent = np.uint32(o_keys[j] >> np.uint64(32))
        if ascending:
            r = np.searchsorted(ids, agent)
            present = r < ids.size and ids[r] == agent
        else:
            present = False
            for r in range(ids.size):
                if ids[r] == agent:
                    present = True
                    break
        if not present:
            stay[j] = True
            n_stay += 1
    total = n_stay + m
    k_out, p_out, s_out = np.empty(total, np.uint64), np.empty(total), np.empty(total)
    x_out, y_out, yaw_out, slip_out = (np.empty((total, keep)), np.empty((total, keep)), np.empty((total, keep)),
                                       np.empty((total, keep)))
    i = j = 0
    for r in range(total):
        while j < n_old and not stay[j]:
            j += 1
        if j < n_old and (i == m or o_keys[j] <= keys[i]):  # a stored pair (ties: stored first, as a stable sort)
            k_out[r], p_out[r], s_out[r] = o_keys[j], o_prob[j], o_stamp[j]
            x_out[r], y_out[r], yaw_out[r], slip_out[r] = o_x[j], o_y[j], o_yaw[j], o_slip[j]
            j += 1
            continue
        k_out[r], p_out[r] = keys[i], prob[i]
        if renew[i]:
            s_out[r] = stamp
            x_out[r], y_out[r], yaw_out[r], slip_out[r] = x[i, :keep], y[i, :keep], yaw[i, :keep], slip[i, :keep]
        else:  # the stored trajectory its next observation must be compared with
            q = np.searchsorted(o_keys, keys[i])
            s_out[r] = o_stamp[q]
            x_out[r], y_out[r], yaw_out[r], slip_out[r] = o_x[q], o_y[q], o_yaw[q], o_slip[q]
        i += 1
    return k_out, p_out, s_out, x_out, y_out, yaw_out, slip_out


def warm_kernels() -> None:
    """Compile (or load from the cache) the state and output-table kernels on one agent."""
    h, u4, no = np.zeros((1, history.HISTORY_LEN)), np.zeros(1, np.uint32), np.zeros(1, np.bool_)
    _join_histories(u4, h, h, h, u4, np.zeros(1), np.zeros(1), 0.0, h.copy(), h.copy(), h.copy(), np.zeros(1, np.int64),
                    no.copy())
    _merge_agents(u4, np.zeros(1), h, h, h, no, u4, 0.0, h, h, h)
    k8, one = np.zeros(1, np.uint64), np.ones(1)
    _keep_pairs(k8, one, one, h, h, h, h, u4, k8, one, no, 0.0, h, h, h, h)
    z, u4 = np.zeros((1, 3)), np.zeros(1, np.uint32)
    for regular in (False, True):
        _fill_table(np.empty(2, PREDICTION_DTYPE), u4, u4, np.zeros(1, np.uint8), np.ones(1), np.ones(2),
                    np.array([0, 1]), np.ones(2), np.zeros(2), regular, 0.0, 0.0, *([z] * 7))


_WARMED: float | None = None


def warm() -> float:
    """Compile or load every kernel of the hot path; returns the seconds it took (0.0 once done in this process)."""
    global _WARMED
    if _WARMED is not None:
        return 0.0
    t0 = time.perf_counter()
    from flash_ros.map import goals, roadmap
    from flash_ros.profiles import experts, features
    gates.warm_kernels()
    roadmap.warm_kernels()
    goals.warm_kernels()
    history.warm_kernels()
    inference.warm_kernels()
    trajectory.warm_kernels()
    features.warm_kernels()
    experts.warm_kernels()
    warm_kernels()
    _WARMED = time.perf_counter() - t0
    return _WARMED


class Predictor:
    """Stateful multi-agent predictor; see the module docstring."""

    _OUT_FIELDS = ('x', 'y', 'yaw', 'speed', 'cov_xx', 'cov_xy', 'cov_yy')

    def __init__(self, cfg: PredictorConfig | None = None, roadmap=None, model=None):
        self.cfg = cfg or PredictorConfig()
        # the compiled kernels load (or compile, cold cache) now, not in the first step
        #: seconds the kernels took to load or compile in this process (0 after the first Predictor)
        self.warm_seconds = warm()
        if self.cfg.method not in ('flash', 'cv', 'da'):
            raise PredictorError(f"Predictor: method must be 'flash', 'cv' or 'da', got {self.cfg.method!r}")
        if self.cfg.output_dt < self.cfg.trajectory.dt - 1e-9:
            raise PredictorError(f'Predictor: output_dt {self.cfg.output_dt} is finer than trajectory.dt '
                                 f'{self.cfg.trajectory.dt}')
        self.roadmap = roadmap
        self.model = model
        if self.cfg.method == 'flash' and self.roadmap is None:
            from flash_ros.map.roadmap import load_for_config
            self.roadmap = load_for_config(self.cfg)
        # the map's local frame: every internal position is relative to it (float64), outputs are not
        self._origin = np.zeros(2) if self.roadmap is None else np.asarray(self.roadmap.origin, np.float64)
        self._shift = {k: float(v) for k, v in zip('xy', self._origin, strict=True) if v != 0.0}
        if self.model is None and self.cfg.method == 'flash':
            from flash_ros.profiles.experts import ProfileModel
            self.model = ProfileModel.load(self.cfg.model_dir or None)
        if self.model is not None:
            self._baselines = self.model.baselines
        else:
            from flash_ros.profiles.experts import load_baselines
            self._baselines = load_baselines(self.cfg.model_dir or None)
        self._t = time_grid(self.cfg.trajectory)
        #: (T+1,) factor of the Flash covariances from calibration.json, None = not scaled
        self._cov_factor = None
        if self.cfg.method == 'flash' and self.cfg.trajectory.calibrated:
            from flash_ros.motion.calibration import load_scale, scale_on_grid
            scale = load_scale(self.cfg.model_dir or None)
            self._cov_factor = None if scale is None else scale_on_grid(scale, self._t)
        n_out = int(np.floor(self.cfg.trajectory.horizon / self.cfg.output_dt + 1e-9))
        self._t_out = (np.arange(1, n_out + 1) * self.cfg.output_dt).astype(np.float64)
        # trajectory columns kept for the next likelihood: up to the longest elapsed time that is not a reset
        horizon_steps = len(self._t) - 1
        need = int(np.ceil(max(self.cfg.max_gap, self.cfg.drop_after) / self.cfg.trajectory.dt)) + 2
        self._keep = min(horizon_steps + 1, need)
        # output sampling plan of `_table`: linear interpolation of the 10 Hz trajectories at the output times
        f = self._t_out / self.cfg.trajectory.dt
        i0 = np.minimum(np.floor(f + 1e-9).astype(np.int64), len(self._t) - 2)
        w = f - i0
        # output times on the trajectory steps: the values are copied, no arithmetic; else (1 - w) a + w b (the
        # last output time clamps to the last segment with weight 1, so the default grid interpolates too)
        self._out_regular = bool(np.all(np.abs(w) < 1e-9))
        self._out_i0 = i0.astype(np.int64)
        self._out_wa, self._out_wb = 1.0 - w, w
        #: (lo, hi) corners of the map in its local frame for the position gate; None = no map
        self._extent = None if self.roadmap is None else tuple(np.asarray(b, np.float64) for b in self.roadmap.bounds)
        self.reset()
        t_warm = time.perf_counter()
        self.warm_error = self._warm_up()
        self.warm_seconds += time.perf_counter() - t_warm

    def warm_frame(self, k: int = 0) -> Frame:
        """Synthetic frame k of the warm-up: two vehicles on the map's longest lane, half a metre off its centre
        line (the offset goals are exercised too), 20 m/s, 2 m further per frame, and one off the map (the
        constant-velocity fallback); all at the origin without a map."""
        objs = empty_objects(3)
        objs['id'] = [1, 2, 3]
        objs['length'], objs['width'], objs['class'] = 4.5, 1.8, 2
        x, y, yaw = np.zeros(3), np.zeros(3), np.zeros(3)
        if self.roadmap is not None and len(self.roadmap.lanes):
            lane = int(np.argmax([ln.length for ln in self.roadmap.lanes]))
            pts, _ = self.roadmap.centreline(lane)
            i = np.minimum([len(pts) // 4, len(pts) // 4 + 15], len(pts) - 2)
            d = pts[i + 1] - pts[i]
            yaw[:2] = np.arctan2(d[:, 1], d[:, 0])
            x[:2], y[:2] = pts[i, 0] - 0.5 * np.sin(yaw[:2]), pts[i, 1] + 0.5 * np.cos(yaw[:2])
            x[2], y[2] = x[0] + 1e4, y[0] + 1e4
        objs['x'] = x + self._origin[0] + 2.0 * k * np.cos(yaw)
        objs['y'] = y + self._origin[1] + 2.0 * k * np.sin(yaw)
        objs['yaw'], objs['vx'], objs['vy'] = yaw, 20.0 * np.cos(yaw), 20.0 * np.sin(yaw)
        return Frame(stamp=0.1 * k, objects=objs)

    def _warm_up(self) -> str:
        """Three synthetic frames (`warm_frame`), then `reset`: the one-off costs of a first frame (goal tables, lane
        lines, kernel dispatch on the real argument types) are paid here, at start-up. Returns '' or why the
        warm-up failed (the predictor itself is unaffected)."""
        try:
            for k in range(3):
                self.step(self.warm_frame(k))
            return ''
        except Exception as exc:  # noqa: BLE001 - an optimisation only: the first real frame then pays instead
            return f'{type(exc).__name__}: {exc}'
        finally:
            self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget every agent (posteriors, histories, trajectories)."""
        self._agents = _Agents.empty()
        self._pairs = _Pairs.empty(self._keep)
        self._stamp: float | None = None
        #: what `commit` keeps: (keys, prob, traj, renew, stamp, agents) of the last `predict`, None once kept
        self._pending: tuple | None = None
        self.last_reset = ''
        self.last_fallback = 0
        self.last_agents: AgentState | None = None
        self.last_heading_off = 0
        self.last_dropped = 0
        self.last_guarded = 0
        self.last_gates = gates.empty_counts()
        self.last_objects = np.zeros(0, OBJECT_DTYPE)
        self.last_trajectories = (np.zeros(0, np.uint64), Trajectories.empty(self._t))

    @property
    def n_agents(self) -> int:
        return len(self._agents.ids)

    def posterior(self, agent_id: int) -> dict[int, float]:
        """Goal id -> posterior of one agent after the last step (for inspection and tests)."""
        self.commit()
        agent = inference.key_agent(self._pairs.keys)
        sel = agent == np.uint32(agent_id)
        goals = (self._pairs.keys[sel] & np.uint64(0xFFFFFFFF)).astype(np.uint32)
        return {int(g): float(p) for g, p in zip(goals, self._pairs.prob[sel], strict=True)}

    # ------------------------------------------------------------------ step
    def step(self, frame: Frame) -> Predictions:
        """Predict every agent of `frame` and keep the state for the next frame (`predict`, then `commit`); see
        the module docstring for the state rules. Its timings include the commit."""
        pred = self.predict(frame)
        t0 = time.perf_counter()
        self.commit()
        ms = (time.perf_counter() - t0) * 1e3
        pred.timings_ms['inference'] += ms
        pred.timings_ms['total'] += ms
        return pred

    def predict(self, frame: Frame) -> Predictions:
        """`step` without keeping the pairs' posteriors and trajectories for the next frame: `commit` does that.
        The node calls `commit` once it has published, so that the frame's latency does not carry it; a commit
        still pending is made first, so `predict` alone is `step` (one frame later)."""
        self.commit()
        t0 = time.perf_counter()
        stamp = float(frame.stamp)
        if not np.isfinite(stamp):
            raise PredictorError(f'Predictor.step: frame stamp {frame.stamp!r} is not finite')
        self.last_reset = ''
        #: (agent, goal) pairs dropped this step: a non-finite trajectory (left out of the output; an agent with
        #: none left gets the CV fallback) or a non-finite likelihood (no evidence from the pair this step)
        self.last_dropped = 0
        if self._stamp is not None:
            last = self._stamp
            if stamp < last:
                self.reset()
                self.last_reset = f'time went backwards ({stamp:.3f} < {last:.3f})'
            elif stamp - last > self.cfg.max_gap:
                self.reset()
                self.last_reset = f'gap of {stamp - last:.3f} s > max_gap {self.cfg.max_gap}'
        objs, self.last_gates = gates.admit(frame.objects, self.cfg.gates, self._extent, self._origin)
        #: the admitted rows of the last frame (sorted by id, yaw wrapped)
        self.last_objects = objs
        self._forget(stamp)
        agents = self._observe(objs, stamp)
        #: AgentState of the last frame (sorted by id): the start state every prediction began from; the node's
        #: typed output reports its speed, accel and lane
        self.last_agents = agents
        t_data = time.perf_counter()

        goal_agent, goal_id, goal_type, traj, finite, t_goals, t_prof = self._trajectories(agents)

        keys = inference.pair_keys(agents.id[goal_agent], goal_id)
        if keys.size > 1 and (keys[1:] < keys[:-1]).any():  # already in key order unless off-map fallbacks
            order = np.argsort(keys, kind='stable')
            keys, goal_agent, goal_id, goal_type = keys[order], goal_agent[order], goal_id[order], goal_type[order]
            traj, finite = traj.take(order), finite[order]
        if keys.size > 1 and (keys[1:] == keys[:-1]).any():
            keep = np.r_[True, keys[1:] != keys[:-1]]  # a duplicated goal id: keep the first
            keys, goal_agent, goal_id, goal_type = keys[keep], goal_agent[keep], goal_id[keep], goal_type[keep]
            traj, finite = traj.take(keep), finite[keep]
        # the bias: the paper's |lateral acceleration|, or (default) what a goal demands beyond following the road
        lat = traj.max_abs_lat_acc if self.cfg.trajectory.paper_exact else traj.max_excess_lat_acc
        prob, renew = self._infer(keys, goal_agent, agents, stamp, lat)
        keys, goal_agent, goal_id, goal_type, prob, renew, traj = self._guard(
            agents, keys, goal_agent, goal_id, goal_type, prob, renew, traj, finite)
        table = self._table(agents, goal_agent, goal_id, goal_type, prob, traj)
        self._pending = (keys, prob, traj, renew, stamp, agents)
        #: (pair keys, Trajectories at 10 Hz) of the last step, for plots and debugging
        self.last_trajectories = (keys, traj)
        t_end = time.perf_counter()
        ms = 1e3
        total = t_end - t0
        data = t_data - t0 + t_goals
        timings = {'data': data * ms, 'profiles': t_prof * ms, 'inference': (total - data - t_prof) * ms,
                   'total': total * ms}
        return Predictions(stamp=stamp, table=table, frame_id=frame.frame_id, timings_ms=timings)

    def commit(self) -> None:
        """Keep the last `predict`'s pairs (posteriors, trajectories) and stamp for the next frame; nothing if
        there is nothing pending."""
        pending, self._pending = self._pending, None
        if pending is not None:
            keys, prob, traj, renew, stamp, agents = pending
            self._remember(keys, prob, traj, renew, stamp, agents)
            self._stamp = stamp

    # ------------------------------------------------------------------ parts
    def _fresh_tracks(self, ids: np.ndarray, x: np.ndarray, y: np.ndarray, stamp: float):
        """The frame's histories joined to the stored ones (`_join_histories`), with every id whose admitted row
        cannot continue its history (gates.implausible_motion) started afresh, as a new agent would be (its pairs
        are forgotten). Returns (ht, hx, hy (n, HISTORY_LEN), src (n,) row in `_agents` of an id that continues
        its track or -1, in_frame (len(_agents),) bool: the stored agent is in the frame, the histories'
        `fit_acceleration` or None)."""
        a = self._agents
        n, k = ids.size, history.HISTORY_LEN
        ht, hx, hy = np.empty((n, k)), np.empty((n, k)), np.empty((n, k))
        src = np.empty(n, np.int64)
        in_frame = np.zeros(len(a.ids), np.bool_)
        self.last_gates['fresh_jump'] = self.last_gates['fresh_accel'] = 0
        if _join_histories(a.ids, a.ht, a.hx, a.hy, ids, x, y, stamp, ht, hx, hy, src, in_frame) == 0:
            return ht, hx, hy, src, in_frame, None
        seen = np.flatnonzero(src >= 0)
        # the fit of the history each row would join (the oldest sample leaves; a repeated stamp replaces the newest)
        fit = history.fit_acceleration(ht, hx, hy, stamp, history.ACCEL_SPAN)
        ax, ay, n_used = (v[seen] for v in fit)
        fitted = np.where(n_used >= history.MIN_FIT_POINTS, np.hypot(ax, ay), 0.0)
        old = src[seen]
        jump, accel = gates.implausible_motion(a.ht[old], a.hx[old], a.hy[old], stamp, x[seen], y[seen],
                                               self.cfg.gates, fitted)
        n_jump, n_accel = int(np.count_nonzero(jump)), int(np.count_nonzero(accel))
        self.last_gates['fresh_jump'], self.last_gates['fresh_accel'] = n_jump, n_accel
        if n_jump or n_accel:
            rows = seen[jump | accel]
            ht[rows, :-1] = hx[rows, :-1] = hy[rows, :-1] = np.nan
            src[rows] = -1
            gone = ids[rows]
            self._pairs = self._pairs.take(~np.isin(inference.key_agent(self._pairs.keys), gone))
            fit = None  # the fresh rows' fit changes
        return ht, hx, hy, src, in_frame, fit

    def _forget(self, stamp: float) -> None:
        """Drop agents unseen for longer than drop_after, with their pairs."""
        a = self._agents
        stale = stamp - a.last_seen > self.cfg.drop_after + 1e-9
        if stale.any():
            self._agents = a.take(~stale)
            gone = np.isin(inference.key_agent(self._pairs.keys), a.ids[stale])
            self._pairs = self._pairs.take(~gone)

    def _observe(self, objs: np.ndarray, stamp: float) -> AgentState:
        """Append the frame to the histories (fresh tracks started, `_fresh_tracks`) and build the AgentState of
        its objects (sorted by id, as `gates.admit` returns them)."""
        ids = objs['id'].astype(np.uint32)
        n = ids.size
        x = objs['x'] - self._origin[0]  # to the map's local frame (float64)
        y = objs['y'] - self._origin[1]
        ht, hx, hy, src, in_frame, fit = self._fresh_tracks(ids, x, y, stamp)
        state = history.kinematics(ht, hx, hy, stamp, objs['vx'], objs['vy'], objs['yaw'], fit=fit)
        # the new agent table: this frame's agents plus the unseen ones not yet dropped, merged in id order
        self._agents = _Agents(*_merge_agents(self._agents.ids, self._agents.last_seen, self._agents.ht,
                                              self._agents.hx, self._agents.hy, in_frame, ids, stamp, ht, hx, hy))
        if self.roadmap is not None and self.cfg.method == 'flash' and n:
            lane = np.asarray(self.roadmap.lane_at(x, y, state.yaw, speed=state.speed), dtype=np.int64)
            # moving vehicles on the map area whose heading fits no lane (wrong way, or a lane we lack)
            off = np.flatnonzero(lane < 0)
            self.last_heading_off = int((self.roadmap.lane_at(x[off], y[off]) >= 0).sum()) if off.size else 0
        else:
            lane = np.full(n, -1, dtype=np.int64)
        return AgentState(id=ids, x=x, y=y, yaw=state.yaw, speed=state.speed, accel=state.accel,
                          length=objs['length'].astype(np.float64), width=objs['width'].astype(np.float64),
                          cls=objs['class'].astype(np.uint8), lane=lane, mean_speed=state.mean_speed)

    def _baseline(self, agents: AgentState) -> Trajectories:
        from flash_ros.profiles.experts import cv_profile, da_profile
        if self.cfg.method == 'da':
            mean, var = da_profile(agents.speed, agents.accel, self._baselines)
        else:
            mean, var = cv_profile(agents.speed, self._baselines)
        return straight_rollout(agents, mean, var, self.cfg.trajectory)

    def _trajectories(self, agents: AgentState):
        """(goal agent index, goal id, goal type, Trajectories, finite rows (finite_rows), goal time, profile time)
        of all pairs."""
        n = len(agents)
        if self.cfg.method != 'flash' or n == 0:
            self.last_fallback = 0
            traj = self._baseline(agents) if n else Trajectories.empty(self._t)
            return (np.arange(n), np.full(n, CV_GOAL_ID, np.uint32), np.full(n, GoalType.FOLLOW_LANE, np.uint8),
                    traj, finite_rows(traj), 0.0, 0.0)
        from flash_ros.map import goals
        from flash_ros.profiles import features
        tg = time.perf_counter()
        gs = goals.extract_goals(self.roadmap, agents, self.cfg.goals, by_id=True)  # rows in pair-key order
        inputs = features.profile_inputs(agents, gs, self.roadmap, self.cfg.features)
        tp = time.perf_counter()
        mean, var = self.model.predict(inputs)
        t_prof = time.perf_counter() - tp
        t_goals = tp - tg
        traj = rollout(agents, gs, mean, var, self.cfg.trajectory, cov_scale=self._cov_factor)
        g_agent = np.asarray(gs.agent, np.int64)
        g_id = np.asarray(gs.goal_id, np.uint32)
        g_type = np.asarray(gs.goal_type, np.uint8)
        finite = finite_rows(traj)  # the rollout's own check, after the covariance scale
        if not finite.all():  # guard: a non-finite trajectory is dropped here, so it reaches neither output nor state
            self.last_dropped += int((~finite).sum())
            traj, g_agent, g_id, g_type = traj.take(finite), g_agent[finite], g_id[finite], g_type[finite]
            finite = finite[finite]
        off = np.ones(n, bool)
        off[g_agent] = False
        self.last_fallback = int(off.sum())
        if off.any():
            idx = np.flatnonzero(off)
            cv = self._baseline(agents.take(idx))
            traj = Trajectories.concatenate([traj, cv])
            finite = np.concatenate([finite, finite_rows(cv)])
            g_agent = np.concatenate([g_agent, idx])
            g_id = np.concatenate([g_id, np.full(idx.size, CV_GOAL_ID, np.uint32)])
            g_type = np.concatenate([g_type, np.full(idx.size, GoalType.FOLLOW_LANE, np.uint8)])
        return g_agent, g_id, g_type, traj, finite, t_goals, t_prof

    def _infer(self, keys: np.ndarray, goal_agent: np.ndarray, agents: AgentState, stamp: float,
               max_lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior of every pair, and which pairs were scored (their stored trajectory is renewed).

        `max_lat` (m,): max |lateral acceleration| (beyond the road's own) of the trajectories predicted now, for
        the bias (paper, Figure 5), which weighs the agents seen for the first time and those scored this step."""
        if keys.size == 0:
            return np.zeros(0), np.zeros(0, bool)
        starts, counts = inference.segments(keys)
        prev = self._pairs
        prior, prev_idx = inference.carry_over(prev.keys, prev.prob, keys, starts, counts)
        # the evidence; the bias weighs every pair of an agent with new evidence, and of an agent with no goal from
        # t-1 (its first observation, or none of its goals survived); a repeated stamp adds nothing
        loglik, has_lik, biased, n_bad = inference.score_pairs(
            prev_idx, prev.stamp, prev.x, prev.y, prev.yaw, prev.tan_slip, stamp, self.cfg.trajectory.dt,
            np.asarray(goal_agent, np.int64), agents.x, agents.y, agents.yaw, starts, counts, self.cfg.inference)
        self.last_dropped += n_bad
        post = inference.update(prior, loglik, has_lik, starts, counts, self.cfg.inference,
                                bias=inference.log_bias(max_lat, self.cfg.inference), biased=biased)
        # renew the stored trajectory of new pairs and of every pair of an agent that was scored (an agent seen
        # twice at the same stamp keeps the trajectories its next observation must be compared with); the pairs
        # of an agent with no goal from t-1 are all new
        return post, (prev_idx < 0) | biased

    def _guard(self, agents: AgentState, keys, goal_agent, goal_id, goal_type, prob, renew, traj: Trajectories,
               finite: np.ndarray):
        """The output guard: a pair with any non-finite number (trajectory or posterior) is dropped and counted
        (`last_dropped`); an agent left with no pair gets the CV fallback with probability 1 (`last_guarded`; its
        CV mode marks it as off the map in the typed output), or, if even that is not finite, no prediction.
        `finite`: finite_rows(traj), known from `_trajectories`."""
        ok = finite & np.isfinite(prob)
        self.last_guarded = 0
        if ok.all():
            return keys, goal_agent, goal_id, goal_type, prob, renew, traj
        self.last_dropped += int((~ok).sum())
        keys, goal_agent, goal_id, goal_type, prob, renew = (v[ok] for v in (keys, goal_agent, goal_id, goal_type,
                                                                            prob, renew))
        traj = traj.take(ok)
        left = np.ones(len(agents), bool)
        left[goal_agent] = False
        idx = np.flatnonzero(left)
        if idx.size:
            cv = self._baseline(agents.take(idx))
            fine = finite_rows(cv)
            idx, cv = idx[fine], cv.take(fine)
            self.last_guarded = int(idx.size)
            traj = Trajectories.concatenate([traj, cv])
            cv_goal = np.full(idx.size, CV_GOAL_ID, np.uint32)
            keys = np.concatenate([keys, inference.pair_keys(agents.id[idx], cv_goal)])
            goal_agent = np.concatenate([goal_agent, idx])
            goal_id = np.concatenate([goal_id, cv_goal])
            goal_type = np.concatenate([goal_type, np.full(idx.size, GoalType.FOLLOW_LANE, np.uint8)])
            prob = np.concatenate([prob, np.ones(idx.size)])
            renew = np.concatenate([renew, np.ones(idx.size, bool)])
            order = np.argsort(keys, kind='stable')
            keys, goal_agent, goal_id, goal_type, prob, renew = (v[order] for v in (keys, goal_agent, goal_id,
                                                                                    goal_type, prob, renew))
            traj = traj.take(order)
        return keys, goal_agent, goal_id, goal_type, prob, renew, traj

    def _table(self, agents: AgentState, goal_agent, goal_id, goal_type, prob, traj: Trajectories) -> np.ndarray:
        """PREDICTION_DTYPE rows, ordered by (id, goal, t): trajectories sampled at the output times (compiled)."""
        m, k = len(goal_agent), self._t_out.size
        table = np.empty(m * k, dtype=PREDICTION_DTYPE)
        if m == 0:
            return table
        f64 = np.float64
        _fill_table(table, agents.id[goal_agent].astype(np.uint32), np.asarray(goal_id, np.uint32),
                    np.asarray(goal_type, np.uint8), np.asarray(prob, f64), self._t_out, self._out_i0, self._out_wa,
                    self._out_wb, self._out_regular, float(self._origin[0]), float(self._origin[1]),
                    *(np.ascontiguousarray(getattr(traj, name), f64) for name in self._OUT_FIELDS))
        return table

    def _remember(self, keys, prob, traj: Trajectories, renew: np.ndarray, stamp: float, agents: AgentState) -> None:
        """Keep this frame's pairs (with the new trajectory where `renew`, else the stored one), and the pairs
        of agents unseen this frame that are not dropped yet, in key order (compiled: `_keep_pairs`)."""
        old = self._pairs
        ids = np.ascontiguousarray(agents.id, np.uint32)
        f64 = np.float64
        self._pairs = _Pairs(*_keep_pairs(old.keys, old.prob, old.stamp, old.x, old.y, old.yaw, old.tan_slip, ids,
                                          np.ascontiguousarray(keys, np.uint64), np.ascontiguousarray(prob, f64),
                                          np.ascontiguousarray(renew, np.bool_), float(stamp),
                                          *(np.ascontiguousarray(getattr(traj, k), f64)
                                            for k in ('x', 'y', 'yaw', 'tan_slip'))))
