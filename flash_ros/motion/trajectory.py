"""Pure-pursuit trajectory generator on a kinematic bicycle (paper, "Pure Pursuit Trajectory Generator").

A motion profile (distance along the target path at 1..5 s) says how fast; the target
path says where. Pure pursuit turns the pair into a physically feasible trajectory:
steering towards a point `lookahead` metres ahead on the path, accelerating towards
the profile's speed `tau` steps ahead, under acceleration, jerk and steering limits.
Position advances by s dt + a dt^2 / 2 per step. `paper_exact` is the paper's law as
published: a fixed l_d = `lookahead` and no lateral-acceleration, lateral-jerk or
steering caps (the longitudinal acceleration and jerk limits of the speed loop stay).
All (agent, goal) pairs of a frame are integrated at once: every array is (m,) or
(m, T+1), and the only Python loop is over the T = horizon / dt time steps.

Geometry (the rule for L and L_r): the wheelbase is `L = wheelbase_ratio * length`
and the centre of mass sits `L_r = rear_ratio * L` ahead of the rear axle. The
bicycle is integrated at the rear axle (where pure pursuit is exact); positions are
reported at the vehicle centre, which is the project's agent reference point, so the
centre is taken to be the centre of mass.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flash_ros.config import TrajectoryConfig
from flash_ros.frame import CURVATURE_CHORD, AgentState

#: Profile knot times [s] of the motion-profile models (distances at 1..5 s).
PROFILE_TIMES = np.arange(1.0, 6.0)

# The lookahead covers at least `cfg.lookahead_time` seconds of travel: l_d = max(lookahead, lookahead_time * v).
# 0 is the paper's fixed l_d; a fixed 10 m at highway speed (0.3-0.6 s ahead) turns a lane change into a
# 1-2 s swerve with 10-50 m/s^2 of lateral acceleration.

#: Smallest length [m] used for the wheelbase rule (NGSIM has a few zero lengths).
MIN_LENGTH = 1.5
#: Chord [m] over which a target path's curvature is measured (angle between the chords before and after a
#: point / the chord): exact on arcs, and blind to the few-cm lateral steps of lane-section joins (a 3 cm step
#: reads as 1.5e-4 1/m, 0.1 m/s^2 at 25 m/s).
#: Below this speed [m/s] a measured yaw rate says little about the steering (tan = L r / v blows up).
YAW_RATE_MIN_SPEED = 2.0


class _UfuncOf:
    """An operand that hands back the ufunc numpy applies to it (the public `__array_ufunc__` protocol)."""

    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *args: object, **kwargs: object) -> np.ufunc:
        return ufunc


def _clip_ufunc() -> Callable[..., np.ndarray]:
    """The ufunc behind np.clip, min(max(x, lo), hi), without np.clip's Python-level wrapper (hot loops).

    Asked of np.clip itself through `__array_ufunc__` (numpy 1.26 and 2.x alike), so the hot loops call
    the very function np.clip would: the same values, bit for bit. np.clip itself where a numpy computes
    clip otherwise. Positional `out` works for both.
    """
    found = np.clip(np.zeros(1), _UfuncOf(), 1.0)
    if isinstance(found, np.ufunc) and found.__name__ == 'clip' and found.nin == 3:
        return found
    return np.clip


_clip = _clip_ufunc()


class TrajectoryError(ValueError):
    """Inputs of `rollout` have inconsistent shapes or invalid values."""


@dataclass
class Trajectories:
    """States of m (agent, goal) pairs at t = k * dt, k = 0..T (column 0 is the start state).

    `yaw` is the body heading, `course` the direction of the centre's velocity (the
    observable the inference compares with: yaw plus the slip angle), `lat_acc` =
    v^2 tan(steer) / L. `cov_*` is the 2-D position covariance in the map frame.
    Derived quantities are properties so the hot path does not pay for them.
    """

    t: np.ndarray  # (T+1,)
    x: np.ndarray  # (m, T+1)
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    lat_acc: np.ndarray
    tan_steer: np.ndarray
    tan_slip: np.ndarray
    cov_xx: np.ndarray
    cov_xy: np.ndarray
    cov_yy: np.ndarray
    #: lateral acceleration that following the target path's own curvature demands, v^2 kappa (0 off the map)
    road_lat: np.ndarray | None = None

    FIELDS = ('x', 'y', 'yaw', 'speed', 'accel', 'lat_acc', 'tan_steer', 'tan_slip', 'cov_xx', 'cov_xy', 'cov_yy',
              'road_lat')

    def __post_init__(self) -> None:
        if self.road_lat is None:
            self.road_lat = np.zeros_like(self.lat_acc)

    def __len__(self) -> int:
        return self.x.shape[0]

    @property
    def steer(self) -> np.ndarray:
        return np.arctan(self.tan_steer)

    @property
    def course(self) -> np.ndarray:
        return self.yaw + np.arctan(self.tan_slip)

    @property
    def cov(self) -> np.ndarray:
        """(m, T+1, 2, 2) covariance matrices."""
        return np.stack([np.stack([self.cov_xx, self.cov_xy], -1), np.stack([self.cov_xy, self.cov_yy], -1)], -2)

    @property
    def max_abs_lat_acc(self) -> np.ndarray:
        """max over the horizon of |lateral acceleration|, (m,)."""
        return np.abs(self.lat_acc).max(axis=1) if self.lat_acc.size else np.zeros(len(self))

    @property
    def max_excess_lat_acc(self) -> np.ndarray:
        """max over the horizon of |lateral acceleration - what following the road demands|, (m,): the
        inference's bias term (a goal pays for its manoeuvre, not for the road's curves)."""
        return np.abs(self.lat_acc - self.road_lat).max(axis=1) if self.lat_acc.size else np.zeros(len(self))

    def take(self, index) -> Trajectories:
        return Trajectories(self.t, *(getattr(self, k)[index] for k in self.FIELDS))

    @staticmethod
    def concatenate(parts: list[Trajectories]) -> Trajectories:
        return Trajectories(parts[0].t, *(np.concatenate([getattr(p, k) for p in parts]) for k in Trajectories.FIELDS))

    @staticmethod
    def empty(t: np.ndarray) -> Trajectories:
        z = np.zeros((0, len(t)))
        return Trajectories(t, *([z] * len(Trajectories.FIELDS)))


def time_grid(cfg: TrajectoryConfig) -> np.ndarray:
    """t = 0, dt, ..., horizon (the horizon rounded to whole steps)."""
    steps = int(round(cfg.horizon / cfg.dt))
    return np.arange(steps + 1) * cfg.dt


@functools.lru_cache(maxsize=32)
def _interp_matrix_cached(t: tuple[float, ...], knots: tuple[float, ...]) -> np.ndarray:
    eye = np.eye(len(knots))
    w = np.stack([np.interp(t, knots, eye[j]) for j in range(len(knots))], axis=1)
    w.flags.writeable = False
    return w


def _interp_matrix(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """W (len(t), len(knots)) such that values_at_knots @ W.T linearly interpolates (held outside)."""
    return _interp_matrix_cached(tuple(np.asarray(t, float).tolist()), tuple(np.asarray(knots, float).tolist()))


def speed_reference(speed0: np.ndarray, mean: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Speed targets on the 10 Hz grid from 1 Hz profile distances, (m, T+1).

    The profile gives distances d_1..d_5 at 1..5 s. Their differences are the mean
    speeds of each second, placed at the middle of the second (0.5, 1.5, ... 4.5 s);
    the current speed anchors t = 0. Speeds are linearly interpolated between these
    knots and the last one is held, so the integral of the reference reproduces the
    profile's distances closely while starting from the observed speed.
    """
    d = np.concatenate([np.zeros((mean.shape[0], 1)), mean], axis=1)
    seg_speed = np.maximum(np.diff(d, axis=1), 0.0)  # (m, 5) mean speed of each second
    knots_v = np.concatenate([speed0[:, None], seg_speed], axis=1)
    knots_t = np.concatenate([[0.0], PROFILE_TIMES - 0.5])
    return knots_v @ _interp_matrix(t, knots_t).T


def variance_along(var: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Variance of distance along the path on the grid, (m, T+1): 0 at t=0, linear between the 1 Hz knots."""
    knots = np.concatenate([np.zeros((var.shape[0], 1)), var], axis=1)
    w = _interp_matrix(t, np.concatenate([[0.0], PROFILE_TIMES]))
    out = knots @ w.T
    return np.maximum(out, 0.0, out=out)


def _prepare_paths(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill trailing NaN points by extending the last segment; return the path and its point spacing (m,).

    The spacing is the mean length of the first segments (paths are uniformly
    resampled, see goals.GoalSet); only the first ones are measured to keep this
    O(m) rather than O(m P) per frame.
    """
    path = np.ascontiguousarray(path, dtype=np.float64)
    if path.ndim != 3 or path.shape[2] != 2 or path.shape[1] < 2:
        raise TrajectoryError(f'rollout: path must be (m, P>=2, 2), got {path.shape}')
    if not np.isfinite(path[:, -1]).all() or not np.isfinite(path[:, :2]).all():
        valid = np.isfinite(path).all(axis=2)
        n_valid = valid.sum(axis=1)
        if (n_valid < 2).any() or (valid != (np.arange(path.shape[1]) < n_valid[:, None])).any():
            raise TrajectoryError('rollout: paths need >= 2 finite leading points (NaN only as trailing padding)')
        rows = np.arange(path.shape[0])
        last, prev = path[rows, n_valid - 1], path[rows, n_valid - 2]
        extra = np.arange(path.shape[1]) - (n_valid[:, None] - 1)  # steps past the last valid point
        ext = last[:, None, :] + extra[..., None] * (last - prev)[:, None, :]
        path = np.where(valid[..., None], path, ext)
    head = np.diff(path[:, :min(path.shape[1], 11)], axis=1)
    seg_len = np.hypot(head[..., 0], head[..., 1])
    if (seg_len <= 1e-9).any():
        raise TrajectoryError('rollout: path has repeated points (zero-length segment)')
    return path, seg_len.mean(axis=1)


def rollout_pairs(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, speed: np.ndarray, accel: np.ndarray,
                  length: np.ndarray, path: np.ndarray, mean: np.ndarray, var: np.ndarray,
                  cfg: TrajectoryConfig, *, tan_steer0: np.ndarray | None = None) -> Trajectories:
    """Integrate pure pursuit for m (agent, goal) pairs given per-pair start states, (m,) each.

    `path` (m, P, 2) is the target path with uniform spacing (trailing NaN padding
    allowed), `mean`/`var` (m, 5) the profile's distance along the path at 1..5 s and
    its variance, `tan_steer0` (m,) the steering state at t=0 (tan of the angle; None: straight).
    """
    m = len(x)
    mean = np.asarray(mean, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    if mean.shape != (m, len(PROFILE_TIMES)) or var.shape != mean.shape:
        raise TrajectoryError(f'rollout: mean and var must be (m, 5), got {mean.shape} and {var.shape}')
    t = time_grid(cfg)
    n = len(t)
    if m == 0:
        return Trajectories.empty(t)
    if path.shape[0] != m:
        raise TrajectoryError(f'rollout: {path.shape[0]} paths for {m} pairs')
    path, spacing = _prepare_paths(path)
    wheelbase = cfg.wheelbase_ratio * np.maximum(np.asarray(length, dtype=np.float64), MIN_LENGTH)
    l_r = cfg.rear_ratio * wheelbase
    dt, ld = cfg.dt, cfg.lookahead
    v0 = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    v_ref = speed_reference(v0, mean, t)

    # complex arithmetic keeps the loop free of transcendental functions (the hot path); the
    # (m, P, 2) float path is viewed as (m*P,) complex without a copy
    n_pts = path.shape[1]
    pz = path.view(np.complex128).reshape(-1)
    last_seg = n_pts - 2
    base = np.arange(m) * n_pts  # flat index of each path's first point
    inv_h = 1.0 / spacing

    target_idx = np.minimum(np.arange(n) + cfg.tau, n - 1)  # speed target tau steps ahead, last one held
    v_tgt = np.ascontiguousarray(v_ref[:, target_idx].T)
    k_wb = cfg.k_steer * wheelbase
    # loop constants as 0-d arrays: a Python float operand costs a conversion on every ufunc call (and the
    # loops pass `out` positionally, except to maximum/minimum where that is deprecated: keyword parsing is
    # measurable at ~2000 calls per rollout)
    lo_a, hi_a = np.array(-cfg.max_accel), np.array(cfg.max_accel)
    dj = np.array(cfg.max_jerk * dt)
    k_speed, dt0, zero = np.array(float(cfg.k_speed)), np.array(dt), np.array(0.0)

    # longitudinal loop first: the speed loop does not depend on the steering, so every per-step
    # quantity derived from the speed can then be computed for all steps at once
    v_all = np.empty((n, m))
    a_all = np.empty((n, m))
    v = v_all[0]
    v[:] = v0
    a = a_all[0]
    np.clip(np.asarray(accel, dtype=np.float64), -cfg.max_accel, cfg.max_accel, out=a)
    tmp, lo_j, hi_j = np.empty(m), np.empty(m), np.empty(m)
    subtract, multiply, add, maximum = np.subtract, np.multiply, np.add, np.maximum
    for k in range(n - 1):
        # P control towards the target tau steps ahead, jerk- then accel-limited (written in place:
        # each step's state is its row of v_all / a_all)
        subtract(v_tgt[k], v, tmp)
        multiply(tmp, k_speed, tmp)
        a_new = a_all[k + 1]
        _clip(tmp, subtract(a, dj, lo_j), add(a, dj, hi_j), a_new)
        _clip(a_new, lo_a, hi_a, a_new)
        a = a_new
        v_new = v_all[k + 1]
        multiply(a, dt0, v_new)
        add(v_new, v, v_new)
        maximum(v_new, zero, out=v_new)  # a standing vehicle stays put (brake at standstill)
        v = v_new
    # adaptive lookahead: l_d = max(lookahead, lookahead_time * v) (see the note at the top); paper mode: fixed l_d
    # (each (T+1, m) array is built in place where it can: these passes are memory-bound)
    paper = bool(cfg.paper_exact)
    if paper:
        ld_m = np.full((n, m), float(ld))
    else:
        ld_m = float(cfg.lookahead_time) * v_all
        np.maximum(ld, ld_m, out=ld_m)
    ld_pts = ld_m * inv_h  # lookahead in path points
    k_over_ld = np.divide(k_wb, ld_m, ld_m)  # tan(steer) = L kappa = L k_steer sin(err) / l_d
    if paper:  # the paper has no lateral limits: |tan(steer)| <= k_steer L / l_d by the pursuit law alone
        bound = np.full((n, m), np.inf)
        step = bound
    else:
        # physical limits on the curvature: |v^2 kappa| <= max_accel, |d(v^2 kappa)/dt| <= max_jerk
        inv_v2 = v_all * v_all
        np.maximum(inv_v2, 1e-6, out=inv_v2)
        np.divide(1.0, inv_v2, inv_v2)
        bound = cfg.max_accel * wheelbase * inv_v2
        np.minimum(bound, np.tan(cfg.max_steer), out=bound)
        step = np.multiply(cfg.max_jerk * dt * wheelbase, inv_v2, inv_v2)
    neg_bound = -bound
    # distance of each step with the acceleration term: s dt + a dt^2 / 2 = (v_k + v_k+1) dt / 2 (also right
    # when the speed stops at 0); the last row only steers
    ds_all = np.empty((n, m))
    np.add(v_all[:-1], v_all[1:], out=ds_all[:-1])
    ds_all[:-1] *= 0.5 * dt
    np.multiply(v_all[-1], dt, out=ds_all[-1])
    # minus the half-step heading change per unit tan(steer): the loop turns the conjugate heading
    nu_gain = ds_all * (-0.5 / wheelbase)
    # ds as complex (imaginary part 0): ds * heading is then a complex-complex product, the same
    # operation numpy performs for a real operand (it casts it to complex), without the cast
    v_dt_c = np.zeros((n, m), dtype=np.complex128)
    v_dt = v_dt_c.real
    v_dt[:] = ds_all
    f_gain = v_dt * inv_h  # progress in points per unit Re(heading * conj(segment)): ds / h^2
    f_gain *= inv_h

    # lateral loop at the rear axle; the observed yaw is the velocity direction, taken as the body heading at t=0
    yaw0 = np.asarray(yaw, dtype=np.float64)
    h = np.exp(1j * yaw0)  # unit heading
    q = (np.asarray(x, dtype=np.float64) + 1j * np.asarray(y, dtype=np.float64)) - l_r * h
    # progress f along the path in units of points (arc length / spacing): start at the projection
    # of the rear axle on the first segment's line
    seg0 = pz[base + 1] - pz[base]
    f = ((q - pz[base]) * seg0.conj()).real * inv_h * inv_h

    # The loop carries the conjugate heading hc = conj(h): the pursuit angle needs g * conj(h) and the
    # progress Re(h_mid * conj(seg)) = Re(conj(h_mid) * seg), so only the position update needs a
    # conjugate. Conjugation is exact, so every value is the one the plain formulation gives.
    out_q = np.empty((n, m), dtype=np.complex128)
    out_hc = np.empty((n, m), dtype=np.complex128)
    out_tan = np.empty((n, m))
    out_q[0] = q
    np.conjugate(h, out_hc[0])
    q, hc = out_q[0], out_hc[0]
    # the start state steers as the agent does now (initial_tan_steer), not straight
    tan_d = np.zeros(m) if tan_steer0 is None else _clip(np.asarray(tan_steer0, np.float64), -bound[0], bound[0])
    pz1 = pz[1:]  # pz1[j] = pz[j + 1]
    g, c, u, u2, cmd, r, lower, upper, df = (np.empty(m) for _ in range(9))
    frac = np.zeros(m, dtype=np.complex128)  # real part = position within the segment, imaginary part stays 0
    tgt, w, seg, hm, hmc, dq, pr = (np.empty(m, dtype=np.complex128) for _ in range(7))
    rotc = np.empty(m, dtype=np.complex128)  # conj of the half-step rotation
    frac_re, rot_re, rot_im, w_im, pr_re = frac.real, rotc.real, rotc.imag, w.imag, pr.real
    c24, c6, half, one = np.array(24.0), np.array(6.0), np.array(0.5), np.array(1.0)
    minimum, divide, conjugate, absolute, fmax = np.minimum, np.divide, np.conjugate, np.absolute, np.fmax
    # per-step rows taken by one zip (cheaper than indexing a dozen arrays every step); the last step only
    # steers, so the next-state rows get a scratch row there
    next_q = itertools.chain(out_q[1:], [np.empty(m, np.complex128)])
    next_hc = itertools.chain(out_hc[1:], [np.empty(m, np.complex128)])
    steps = zip(ld_pts, k_over_ld, step, neg_bound, bound, out_tan, nu_gain, v_dt_c, f_gain, next_q, next_hc,
                strict=True)
    base_f, last_f = base.astype(np.float64), np.full(m, float(last_seg))
    gm, i_f, jf = np.empty(m), np.empty(m), np.empty(m)
    trunc = np.trunc
    for k, (ld_k, kol_k, st, nb_k, b_k, tan_k, nu_k, vdt_k, fg_k, q_next, hc_next) in enumerate(steps):
        # pure pursuit: goal point `lookahead` ahead of the projection, in the body frame
        add(f, ld_k, g)
        fmax(g, zero, out=g)  # fmax: a NaN pair (non-finite input) indexes point 0 and stays NaN, never out of range
        # segment index i = min(trunc(g), last_seg), as a float (exact), and the position g - i within it
        minimum(g, last_f, out=gm)
        trunc(gm, i_f)
        subtract(g, i_f, frac_re)
        j = add(i_f, base_f, jf).astype(np.int64)
        p0 = pz[j]
        subtract(pz1[j], p0, seg)
        multiply(frac, seg, tgt)
        add(tgt, p0, tgt)
        subtract(tgt, q, tgt)  # g - i > 1: extrapolated past the path's end
        multiply(tgt, hc, w)
        multiply(kol_k, w_im, cmd)
        divide(cmd, absolute(w, r), cmd)
        maximum(subtract(tan_d, st, lower), nb_k, out=lower)
        minimum(add(tan_d, st, upper), b_k, out=upper)
        tan_d = _clip(cmd, lower, upper, tan_k)
        if k == n - 1:
            break
        # bicycle step along the mid-step heading; the half-step rotation by its 4th-order series
        # (|dtheta| <= ds tan(max_steer) / L, or ds k_steer / l_d in paper mode: inside its accuracy); u is
        # minus the angle, so the series gives conj(rot) directly: (1 - u2 (1/2 - u2/24)) + i u (1 - u2/6)
        multiply(nu_k, tan_d, u)
        multiply(u, u, u2)
        divide(u2, c24, c)
        subtract(half, c, c)
        multiply(c, u2, c)
        subtract(one, c, rot_re)
        divide(u2, c6, c)
        subtract(one, c, c)
        multiply(u, c, rot_im)
        multiply(hc, rotc, hmc)  # conj of the mid-step heading
        conjugate(hmc, hm)
        q = add(q, multiply(vdt_k, hm, dq), q_next)
        hc = multiply(hmc, rotc, hc_next)
        # progress: speed along the path direction at the goal point (the path is smooth on that scale)
        multiply(hmc, seg, pr)
        add(f, multiply(fg_k, pr_re, df), f)

    out_h = np.conjugate(out_hc, out=out_hc)
    out_v, out_a = v_all, a_all
    h = out_h.T  # |h| stays 1 to ~1e-9: the series' error is O(u^6) per step
    tan_d, v_r = np.ascontiguousarray(out_tan.T), np.ascontiguousarray(out_v.T)
    wb, lr = wheelbase[:, None], l_r[:, None]
    centre = out_q.T + lr * h
    yaw_t = np.empty((m, n))
    yaw_t[:, 0] = yaw0
    # heading increments summed along time in the loops' (step, pair) layout, one row at a time (numpy's
    # cumsum runs one pair at a time over 50 steps, slower than 50 calls over all pairs); the same products
    # and the same sequential sums as np.cumsum
    dyaw = ds_all[:-1] * out_tan[:-1]
    dyaw /= wheelbase
    for k in range(1, n - 1):
        add(dyaw[k - 1], dyaw[k], out=dyaw[k])
    dyaw += yaw0
    yaw_t[:, 1:] = dyaw.T
    tan_slip = lr / wb * tan_d
    lat_acc = v_r * v_r
    lat_acc *= tan_d
    lat_acc /= wb
    speed_c = tan_slip * tan_slip  # the centre moves faster than the rear axle in a turn: v sqrt(1 + tan_slip^2)
    speed_c += 1.0
    np.sqrt(speed_c, out=speed_c)
    speed_c *= v_r

    # covariance: along the body heading (the slip angle is a few hundredths of a radian)
    var_lon = variance_along(var, t)
    sd_lat = cfg.lateral_sigma0 + cfg.lateral_sigma_rate * t
    cxx, cxy, cyy = _covariance(np.ascontiguousarray(h.real), np.ascontiguousarray(h.imag), var_lon, sd_lat * sd_lat)
    return Trajectories(t, np.ascontiguousarray(centre.real), np.ascontiguousarray(centre.imag), yaw_t, speed_c,
                        np.ascontiguousarray(out_a.T), lat_acc, tan_d, tan_slip, cxx, cxy, cyy)


def _covariance(c: np.ndarray, s: np.ndarray, var_lon: np.ndarray,
                var_lat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xx, xy, yy) of R diag(var_lon, var_lat) R^T with R the rotation of direction (c, s)."""
    c2 = c * c
    s2 = 1.0 - c2
    xx = c2 * var_lon
    xx += s2 * var_lat
    xy = c * s
    xy *= var_lon - var_lat
    yy = s2 * var_lon
    yy += c2 * var_lat
    return xx, xy, yy


def rotated_covariance(heading: np.ndarray, var_lon: np.ndarray,
                       var_lat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xx, xy, yy) of R diag(var_lon, var_lat) R^T for heading angles of any shape."""
    return _covariance(np.cos(heading), np.sin(heading), var_lon, var_lat)


def path_curvature(path: np.ndarray, spacing: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Signed curvature (left positive) of uniform paths (m, P, 2) at arc lengths s (m, K) from their start.

    From the chords of CURVATURE_CHORD metres before and after the point: cross(u, v) / chord^3, the sine
    of the angle between them over the chord (the angle itself to 1 % below 0.25 rad: radii above 80 m);
    points closer than a chord to an end use the nearest full pair of chords.
    """
    m, p, _ = path.shape
    w = np.maximum(np.rint(CURVATURE_CHORD / spacing).astype(np.int64), 1)  # (m,) chord in points
    w = np.minimum(w, max((p - 1) // 2, 1))
    i = np.rint(np.asarray(s, np.float64) / spacing[:, None]).astype(np.int64)
    i = np.clip(i, w[:, None], np.maximum(p - 1 - w, w)[:, None])
    flat = path.reshape(-1, 2)
    j = i + (np.arange(m) * p)[:, None]
    wc = w[:, None]
    a, b, c = flat[j - wc], flat[j], flat[np.minimum(j + wc, (np.arange(m) * p + p - 1)[:, None])]
    u, v = b - a, c - b
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    return cross / ((w * spacing) ** 3)[:, None]


def initial_tan_steer(kappa0: np.ndarray, wheelbase: np.ndarray, speed: np.ndarray,
                      yaw_rate: np.ndarray | None = None) -> np.ndarray:
    """Steering state (tan of the angle) of each pair at t=0: L r / v from a measured yaw rate r where there is
    one (finite, speed >= YAW_RATE_MIN_SPEED), else L kappa0, the target path's curvature at its start (a
    vehicle on a curve is already steering with it; its path's curvature is the road's)."""
    tan = wheelbase * np.asarray(kappa0, np.float64)
    if yaw_rate is not None:
        r = np.asarray(yaw_rate, np.float64)
        v = np.asarray(speed, np.float64)
        ok = np.isfinite(r) & (v >= YAW_RATE_MIN_SPEED)
        tan = np.where(ok, wheelbase * r / np.where(ok, v, 1.0), tan)
    return tan


def road_lateral_demand(traj: Trajectories, kappa: np.ndarray, spacing: np.ndarray) -> np.ndarray:
    """(m, T+1) lateral acceleration that following each target path demands at the rollout's progress along
    it: v^2 kappa(s), s the distance travelled (paths start at the agent's projection), `kappa` (m, P) the
    path's curvature at its points `spacing` (m,) apart."""
    m, p = kappa.shape
    dt = np.diff(traj.t)
    s = np.zeros_like(traj.speed)
    np.cumsum(0.5 * (traj.speed[:, 1:] + traj.speed[:, :-1]) * dt, axis=1, out=s[:, 1:])
    # a non-finite rollout (dropped later by the predictor's guard) reads point 0 and stays non-finite
    idx = np.clip(np.rint(np.where(np.isfinite(s), s, 0.0) / spacing[:, None]), 0, p - 1).astype(np.int64)
    idx += (np.arange(m) * p)[:, None]
    return traj.speed * traj.speed * kappa.reshape(-1)[idx]


def rollout(agents: AgentState, goals, mean: np.ndarray, var: np.ndarray, cfg: TrajectoryConfig) -> Trajectories:
    """Trajectories of every goal of `goals` (a GoalSet: `.agent` index into agents, `.path`, `.kappa`), each
    starting from the agent's current steering (initial_tan_steer), with the road's own lateral demand in
    `road_lat`. Without `goals.kappa` the curvature is measured on the paths (path_curvature)."""
    idx = np.asarray(goals.agent, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= len(agents)):
        raise TrajectoryError(f'rollout: goal agent index out of range [0, {len(agents)})')
    a = agents.take(idx)
    path = np.asarray(goals.path)
    if idx.size == 0:
        return rollout_pairs(a.x, a.y, a.yaw, a.speed, a.accel, a.length, path, mean, var, cfg)
    kappa = getattr(goals, 'kappa', None)
    _, spacing = _prepare_paths(path)
    if kappa is None:
        kappa = path_curvature(path, spacing, np.arange(path.shape[1])[None, :] * spacing[:, None])
    wheelbase = cfg.wheelbase_ratio * np.maximum(np.asarray(a.length, dtype=np.float64), MIN_LENGTH)
    tan0 = initial_tan_steer(kappa[:, 0], wheelbase, a.speed, getattr(a, 'yaw_rate', None))
    traj = rollout_pairs(a.x, a.y, a.yaw, a.speed, a.accel, a.length, path, mean, var, cfg, tan_steer0=tan0)
    traj.road_lat = road_lateral_demand(traj, kappa, spacing)
    return traj


def straight_rollout(agents: AgentState, mean: np.ndarray, var: np.ndarray, cfg: TrajectoryConfig) -> Trajectories:
    """Baseline trajectories along each agent's heading: distances interpolated from a 1 Hz profile.

    Used by the CV/DA baselines and as the fallback for agents off the map. The
    distance profile is interpolated linearly between 0 and the 1..5 s knots (exact
    for constant velocity); speed and acceleration are its finite differences.
    """
    t = time_grid(cfg)
    m = len(agents)
    mean = np.asarray(mean, dtype=np.float64).reshape(m, len(PROFILE_TIMES))
    var = np.asarray(var, dtype=np.float64).reshape(m, len(PROFILE_TIMES))
    w = _interp_matrix(t, np.concatenate([[0.0], PROFILE_TIMES]))
    d = np.concatenate([np.zeros((m, 1)), mean], axis=1) @ w.T  # (m, T+1)
    # beyond the last knot the interpolation holds: extrapolate with the last second's speed instead
    tail = t > PROFILE_TIMES[-1]
    if tail.any():
        d[:, tail] = mean[:, -1:] + (mean[:, -1:] - mean[:, -2:-1]) * (t[tail] - PROFILE_TIMES[-1])
    heading = np.repeat(np.asarray(agents.yaw, dtype=np.float64)[:, None], len(t), axis=1)
    x = agents.x[:, None] + d * np.cos(heading)
    y = agents.y[:, None] + d * np.sin(heading)
    speed = np.empty_like(d)
    speed[:, 0] = agents.speed
    speed[:, 1:] = np.diff(d, axis=1) / cfg.dt
    accel = np.zeros_like(d)
    accel[:, 1:] = np.diff(speed, axis=1) / cfg.dt
    zero = np.zeros_like(d)
    sd_lat = cfg.lateral_sigma0 + cfg.lateral_sigma_rate * t
    cxx, cxy, cyy = rotated_covariance(heading, variance_along(var, t), np.broadcast_to(sd_lat ** 2, d.shape))
    return Trajectories(t, x, y, heading, speed, accel, zero, zero, zero, cxx, cxy, cyy)
