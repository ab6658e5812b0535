"""Pure-pursuit trajectory generator on a kinematic bicycle (paper, "Pure Pursuit Trajectory Generator").

A motion profile (distance along the target path at 1..5 s) says how fast; the target
path says where. Pure pursuit turns the pair into a physically feasible trajectory:
steering towards a point `lookahead` metres ahead on the path, accelerating towards
the profile's speed `tau` steps ahead, under acceleration, jerk and steering limits.
Position advances by s dt + a dt^2 / 2 per step. `paper_exact` is the paper's law as
published: a fixed l_d = `lookahead` and no lateral-acceleration, lateral-jerk or
steering caps (the longitudinal acceleration and jerk limits of the speed loop stay).
All (agent, goal) pairs of a frame are integrated by one compiled kernel (numba,
`_pursuit_kernel`); its inputs and outputs are (m,) or (m, T+1) arrays.

Geometry (the rule for L and L_r): the wheelbase is `L = wheelbase_ratio * length`
and the centre of mass sits `L_r = rear_ratio * L` ahead of the rear axle. The
bicycle is integrated at the rear axle (where pure pursuit is exact); positions are
reported at the vehicle centre, which is the project's agent reference point, so the
centre is taken to be the centre of mass.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from flash_ros.config import TrajectoryConfig
from flash_ros.frame import CURVATURE_CHORD, AgentState, TargetPaths
from flash_ros.jit import clip as _clip
from flash_ros.jit import maximum as _max
from flash_ros.jit import minimum as _min
from flash_ros.jit import njit, pairwise_sum
from flash_ros.jit import path_point as _point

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
    #: (m,) set by the rollout: every value of the row that is published or stored (x, y, yaw, speed, tan_slip,
    #: lat_acc, cov) is finite; and max over the horizon of |lat_acc - road_lat| (None: not computed)
    finite: np.ndarray | None = None
    excess: np.ndarray | None = None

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
        if self.excess is not None:
            return self.excess
        return np.abs(self.lat_acc - self.road_lat).max(axis=1) if self.lat_acc.size else np.zeros(len(self))

    def take(self, index) -> Trajectories:
        checks = (None if getattr(self, k) is None else getattr(self, k)[index] for k in ('finite', 'excess'))
        return Trajectories(self.t, *(getattr(self, k)[index] for k in self.FIELDS), *checks)

    @staticmethod
    def concatenate(parts: list[Trajectories]) -> Trajectories:
        extra = [None if any(getattr(p, k) is None for p in parts) else np.concatenate([getattr(p, k) for p in parts])
                 for k in ('finite', 'excess')]
        return Trajectories(parts[0].t, *(np.concatenate([getattr(p, k) for p in parts]) for k in Trajectories.FIELDS),
                            *extra)

    @staticmethod
    def empty(t: np.ndarray) -> Trajectories:
        z = np.zeros((0, len(t)))
        return Trajectories(t, *([z] * len(Trajectories.FIELDS)), finite=np.zeros(0, bool), excess=np.zeros(0))


def time_grid(cfg: TrajectoryConfig) -> np.ndarray:
    """t = 0, dt, ..., horizon (the horizon rounded to whole steps); a fresh copy of `_grid(cfg).t`."""
    return _grid(cfg).t.copy()


@functools.lru_cache(maxsize=32)
def _interp_matrix_cached(t: tuple[float, ...], knots: tuple[float, ...]) -> np.ndarray:
    eye = np.eye(len(knots))
    w = np.stack([np.interp(t, knots, eye[j]) for j in range(len(knots))], axis=1)
    w.flags.writeable = False
    return w


def _interp_matrix(t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """W (len(t), len(knots)) such that values_at_knots @ W.T linearly interpolates (held outside)."""
    return _interp_matrix_cached(tuple(np.asarray(t, float).tolist()), tuple(np.asarray(knots, float).tolist()))


#: Knot times [s] of the speed reference: the current speed at 0, each profile second's mean speed at its middle.
SPEED_KNOTS = np.concatenate([[0.0], PROFILE_TIMES - 0.5])
#: Knot times [s] of the variance along the path: 0 at t = 0, the profile's variances at 1..5 s.
VARIANCE_KNOTS = np.concatenate([[0.0], PROFILE_TIMES])


def _two_knot_plan(t: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, wa, wb), (len(t),) each: np.interp of knot values at t is wa v[lo] + wb v[lo + 1] (held outside the
    knots: a weight of 1 on the end knot and 0 on its neighbour), the weights np.interp gives the unit vectors."""
    w = _interp_matrix(t, knots)  # (len(t), K): at most two non-zero weights per row, on neighbouring knots
    lo = np.minimum(np.argmax(w != 0.0, axis=1), len(knots) - 2)
    rows = np.arange(len(t))
    return lo.astype(np.int64), w[rows, lo].copy(), w[rows, lo + 1].copy()


@dataclass(frozen=True)
class _Grid:
    """Per-config constants of a rollout (computed once per distinct config values, `_grid`; shared: never
    written to)."""

    t: np.ndarray  # (T+1,) time grid
    speed_plan: tuple  # `_two_knot_plan` of the speed knots (SPEED_KNOTS) at each step's target time
    var_plan: tuple  # `_two_knot_plan` of the variance knots (VARIANCE_KNOTS) at each step
    var_lat: np.ndarray  # (T+1,) lateral variance (lateral_sigma0 + lateral_sigma_rate t)^2
    dts: np.ndarray  # (T,) step lengths of the grid


@functools.lru_cache(maxsize=32)
def _grid_cached(horizon: float, dt: float, tau: int, sigma0: float, sigma_rate: float) -> _Grid:
    t = np.arange(int(round(horizon / dt)) + 1) * dt
    n = len(t)
    sd_lat = sigma0 + sigma_rate * t
    target = np.minimum(np.arange(n) + tau, n - 1)  # the speed target: tau steps ahead, the last one held
    return _Grid(t=t, speed_plan=_two_knot_plan(t[target], SPEED_KNOTS), var_plan=_two_knot_plan(t, VARIANCE_KNOTS),
                 var_lat=sd_lat * sd_lat, dts=np.diff(t))


def _grid(cfg: TrajectoryConfig) -> _Grid:
    """The `_Grid` of a config."""
    return _grid_cached(float(cfg.horizon), float(cfg.dt), int(cfg.tau), float(cfg.lateral_sigma0),
                        float(cfg.lateral_sigma_rate))


@njit(inline='always')
def _speed_knots(v0, mean, i, kv):
    """kv (6,): the speed reference's knot values of pair i. The profile gives distances d_1..d_5 at 1..5 s;
    their differences are the mean speeds of each second (placed at its middle, SPEED_KNOTS), floored at 0;
    the current speed v0 anchors t = 0. Interpolated between the knots and held after the last, the reference
    integrates to about the profile's distances while it starts from the observed speed."""
    kv[0] = v0[i]
    kv[1] = _max(mean[i, 0], 0.0)
    for j in range(1, 5):
        kv[j + 1] = _max(mean[i, j] - mean[i, j - 1], 0.0)


@njit(inline='always')
def _variance_knots(var, i, kvv):
    """kvv (6,): the knot values (VARIANCE_KNOTS) of pair i's variance of the distance along the path: 0 at t = 0,
    then the profile's variances at 1..5 s."""
    kvv[0] = 0.0
    for j in range(5):
        kvv[j + 1] = var[i, j]


@njit(inline='always')
def _variance_between(wa, wb, left, right):
    """The variance at a step from the values of its two knots (`_variance_knots`) and their weights
    (`_Grid.var_plan`): linear between them, floored at 0."""
    return _max(wa * left + wb * right, 0.0)


@njit
def _variance_kernel(var, lo, wa, wb, out):
    """out (m, T+1): the variance of every pair and step (`_variance_between`)."""
    kvv = np.empty(6)
    for i in range(var.shape[0]):
        _variance_knots(var, i, kvv)
        for k in range(lo.size):
            out[i, k] = _variance_between(wa[k], wb[k], kvv[lo[k]], kvv[lo[k] + 1])


def variance_along(var: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Variance of distance along the path on the grid t, (m, T+1) (`_variance_between`, as the rollout's kernel)."""
    var = np.ascontiguousarray(var, np.float64)
    out = np.empty((var.shape[0], len(t)))
    _variance_kernel(var, *_two_knot_plan(np.asarray(t, np.float64), VARIANCE_KNOTS), out)
    return out


def _prepare_paths(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill trailing NaN points by extending the last segment; return the path and its point spacing (m,).

    The spacing is the mean length of the first segments (paths are uniformly
    resampled, see goals.GoalSet); only the first ones are measured to keep this
    O(m) rather than O(m P) per frame (compiled: `_spacing_kernel`).
    """
    path = np.ascontiguousarray(path, dtype=np.float64)
    if path.ndim != 3 or path.shape[2] != 2 or path.shape[1] < 2:
        raise TrajectoryError(f'rollout: path must be (m, P>=2, 2), got {path.shape}')
    status, spacing = _spacing_status(TargetPaths.of_arrays(path))
    if status == 1:  # a NaN end or start: trailing padding, extended (else an error)
        valid = np.isfinite(path).all(axis=2)
        n_valid = valid.sum(axis=1)
        if (n_valid < 2).any() or (valid != (np.arange(path.shape[1]) < n_valid[:, None])).any():
            raise TrajectoryError('rollout: paths need >= 2 finite leading points (NaN only as trailing padding)')
        rows = np.arange(path.shape[0])
        last, prev = path[rows, n_valid - 1], path[rows, n_valid - 2]
        extra = np.arange(path.shape[1]) - (n_valid[:, None] - 1)  # steps past the last valid point
        ext = last[:, None, :] + extra[..., None] * (last - prev)[:, None, :]
        path = np.where(valid[..., None], path, ext)
        status, spacing = _spacing_status(TargetPaths.of_arrays(path))
    if status == 2:
        raise TrajectoryError('rollout: path has repeated points (zero-length segment)')
    return path, spacing


@njit
def _spacing_kernel(pts, nrm, own, row, nrow, shift, n_points, spacing):
    """spacing[i]: mean length of the first (up to 10) segments of path i of a TargetPaths, summed in numpy's
    pairwise order (np.mean's). Returns 1 if a path's first two or last point is not finite (nothing computed), 2
    if a measured segment has length <= 1e-9 (a repeated point), else 0."""
    m = row.size
    for i in range(m):
        for j in (0, 1, n_points - 1):
            px, py = _point(pts, nrm, own, row, nrow, shift, i, j)
            if not (np.isfinite(px) and np.isfinite(py)):
                return 1
    n = min(n_points, 11) - 1
    seg = np.empty(n)
    status = 0
    for i in range(m):
        px, py = _point(pts, nrm, own, row, nrow, shift, i, 0)
        for j in range(n):
            qx, qy = _point(pts, nrm, own, row, nrow, shift, i, j + 1)
            seg[j] = np.hypot(qx - px, qy - py)
            if seg[j] <= 1e-9:
                status = 2
            px, py = qx, qy
        spacing[i] = pairwise_sum(seg) / n
    return status


def _spacing_status(paths: TargetPaths) -> tuple[int, np.ndarray]:
    """(`_spacing_kernel`'s status, the point spacing (m,)) of paths."""
    spacing = np.empty(len(paths))
    status = _spacing_kernel(paths.points, paths.normals, paths.own, paths.row, paths.normal_row, paths.shift,
                             paths.n_points, spacing)
    return status, spacing


def _paths_spacing(paths: TargetPaths) -> np.ndarray:
    """Point spacing (m,) of paths read in place (all finite, no repeated points, else TrajectoryError)."""
    status, spacing = _spacing_status(paths)
    if status == 1:
        raise TrajectoryError('rollout: a target path has a non-finite point')
    if status == 2:
        raise TrajectoryError('rollout: path has repeated points (zero-length segment)')
    return spacing


def rollout_pairs(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, speed: np.ndarray, accel: np.ndarray,
                  length: np.ndarray, path: np.ndarray, mean: np.ndarray, var: np.ndarray,
                  cfg: TrajectoryConfig, *, tan_steer0: np.ndarray | None = None,
                  kappa: np.ndarray | None = None) -> Trajectories:
    """Integrate pure pursuit for m (agent, goal) pairs given per-pair start states, (m,) each.

    `path` (m, P, 2) is the target path with uniform spacing (trailing NaN padding
    allowed), `mean`/`var` (m, 5) the profile's distance along the path at 1..5 s and
    its variance, `tan_steer0` (m,) the steering state at t=0 (tan of the angle; None: straight),
    `kappa` (m, P) the paths' curvature at their points (then `road_lat` is the road's own lateral
    demand, road_lateral_demand; None: zeros).
    """
    m = len(x)
    mean = np.asarray(mean, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    if mean.shape != (m, len(PROFILE_TIMES)) or var.shape != mean.shape:
        raise TrajectoryError(f'rollout: mean and var must be (m, 5), got {mean.shape} and {var.shape}')
    grid = _grid(cfg)
    if m == 0:
        return Trajectories.empty(grid.t)
    if path.shape[0] != m:
        raise TrajectoryError(f'rollout: {path.shape[0]} paths for {m} pairs')
    path, spacing = _prepare_paths(path)
    if kappa is not None and np.shape(kappa) != path.shape[:2]:
        raise TrajectoryError(f'rollout: kappa must be (m, P) = {path.shape[:2]}, got {np.shape(kappa)}')
    return _rollout_prepared(x, y, yaw, speed, accel, _wheelbase(length, cfg), TargetPaths.of_arrays(path, kappa),
                             spacing, mean, var, cfg, tan_steer0, grid)


def _wheelbase(length: np.ndarray, cfg: TrajectoryConfig) -> np.ndarray:
    """L = wheelbase_ratio * max(length, MIN_LENGTH), (m,) float64."""
    return cfg.wheelbase_ratio * np.maximum(np.asarray(length, dtype=np.float64), MIN_LENGTH)


def _rollout_prepared(x, y, yaw, speed, accel, wheelbase, paths: TargetPaths, spacing, mean, var,
                      cfg: TrajectoryConfig, tan_steer0, grid: _Grid, cov_scale=None) -> Trajectories:
    """rollout_pairs on finite paths (TargetPaths, read in place; their curvature, if known, gives `road_lat`) of
    known spacing and on wheelbases (_wheelbase): the profile's knots here, the integration compiled. `cov_scale`
    (T+1,): a factor of the covariances at each step (None: 1)."""
    m, n = len(x), len(grid.t)
    f64 = np.float64
    v0 = np.maximum(np.asarray(speed, dtype=f64), 0.0)
    tan0 = np.zeros(m) if tan_steer0 is None else np.asarray(tan_steer0, f64)
    with_road = paths.kappa is not None
    kap, krow = (paths.kappa, paths.kappa_row) if with_road else (np.zeros(1), np.zeros(m, np.int64))
    scale = np.ones(n) if cov_scale is None else np.ascontiguousarray(cov_scale, f64)
    out = np.empty((12, m, n))
    finite, excess = np.empty(m, np.bool_), np.empty(m)
    _pursuit_kernel(np.asarray(x, f64), np.asarray(y, f64), np.asarray(yaw, f64), v0, np.asarray(accel, f64),
                    wheelbase, paths.points, paths.normals, paths.own, paths.row, paths.normal_row, paths.shift,
                    int(paths.n_points), 1.0 / spacing, np.ascontiguousarray(mean, f64), np.ascontiguousarray(var, f64),
                    *grid.speed_plan, *grid.var_plan, grid.var_lat, scale, tan0, kap, krow, spacing, grid.dts,
                    with_road, bool(cfg.paper_exact), float(cfg.dt), float(cfg.lookahead),
                    float(cfg.lookahead_time), float(cfg.k_steer), float(cfg.k_speed), float(cfg.max_accel),
                    float(cfg.max_jerk), float(np.tan(cfg.max_steer)), float(cfg.rear_ratio), out, finite, excess)
    # x, y, yaw, speed, accel, lat_acc, tan_steer, tan_slip, cov_xx, cov_xy, cov_yy, road_lat
    return Trajectories(grid.t, *out, finite=finite, excess=excess)


@njit(inline='always')
def _rint_index(x, last):
    """int(clip(np.rint(x), 0, last)) for x >= 0 (round half to even); a non-finite x gives 0."""
    if not x < 1e18:  # NaN or inf (never from a finite rollout)
        return 0
    return min(max(int(np.rint(x)), 0), last)  # rint: the CPU's round-half-even, branch-free


#: Pairs integrated together (step-major inside a block): enough independent chains for the CPU to overlap and
#: vectorise, few enough that the block's buffers stay in the L1/L2 cache (the kernel at 32 pairs: 7 % faster
#: than at 16 or 64, 13 % than at 128, on a 500-agent frame).
_BLOCK = 32


@njit
def _pursuit_kernel(x, y, yaw, v0, accel, wheelbase, pts, nrm, own, row, nrow, shift, n_points, inv_h, mean, var,
                    s_lo, s_wa, s_wb, v_lo, v_wa, v_wb, var_lat, cov_scale, tan0, kappa, krow, spacing, dts, with_road,
                    paper, dt, ld, ld_time,
                    k_steer, k_speed, max_accel, max_jerk, max_tan, rear_ratio, out, finite, excess):
    """The pure-pursuit integration of every pair over the T steps (see the module doc).

    Step-major with the pairs inside (the pairs are independent, so the CPU overlaps them; a pair's own
    steps form one long dependency chain), per block of _BLOCK pairs: the longitudinal loop with the terms that
    depend on the speed, the pursuit steps, then the outputs from the rear-axle states, all on block-local
    [step, pair] buffers, copied into the outputs' [pair, step] rows at the end. Complex quantities are carried as
    (real, imaginary) pairs; the loop carries the conjugate heading hc (the pursuit angle needs g * conj(h), the
    progress Re(conj(h_mid) * seg)); the half-step rotation is its 4th-order series (|dtheta| <= ds tan(max_steer)
    / L, or ds k_steer / l_d in paper mode). Outputs (12, m, T+1): x, y, yaw, speed, accel, lat_acc, tan_steer,
    tan_slip, cov_xx, cov_xy, cov_yy, road_lat.
    """
    m, n = v0.size, var_lat.size
    last_seg = float(n_points - 2)
    dj = max_jerk * dt
    half_dt = 0.5 * dt
    qr, qi, hcr, hci = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    f, tan_d = np.empty(m), np.empty(m)
    inv_wb = 1.0 / wheelbase
    nu_c = -0.5 * inv_wb  # minus the half-step heading change per unit distance and unit tan(steer)
    # lateral loop at the rear axle; the observed yaw is taken as the body heading at t=0
    for i in range(m):
        wb = wheelbase[i]
        l_r = rear_ratio * wb
        hr, hi = np.cos(yaw[i]), np.sin(yaw[i])
        qr[i] = x[i] - l_r * hr
        qi[i] = y[i] - l_r * hi
        p0r, p0i = _point(pts, nrm, own, row, nrow, shift, i, 0)
        p1r, p1i = _point(pts, nrm, own, row, nrow, shift, i, 1)
        s0r, s0i = p1r - p0r, p1i - p0i
        # progress along the path in points: the projection of the rear axle on the first segment's line
        f[i] = ((qr[i] - p0r) * s0r + (qi[i] - p0i) * s0i) * inv_h[i] * inv_h[i]
        hcr[i], hci[i] = hr, -hi
        b0 = np.inf if paper else _min(max_accel * wb * (1.0 / _max(v0[i] * v0[i], 1e-6)), max_tan)
        tan_d[i] = _clip(tan0[i], -b0, b0)  # the start state steers as the agent does now
    # per block of pairs, step-major: at each step short loops over the block's pairs, on block-local buffers laid
    # out [step, pair] (contiguous over the pairs, so every loop but the path gather vectorises; on the outputs'
    # [pair, step] strides the kernel ran 17-20 % longer); the buffers stay in the L1/L2 cache
    lo_b, hi_b = np.empty(_BLOCK), np.empty(_BLOCK)
    frac_b, j_b = np.empty(_BLOCK), np.empty(_BLOCK, np.int64)
    pr_b, pi_b, sr_b, si_b = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    s_qr, s_qi, s_cr, s_ci, s_f, s_td = (np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK),
                                         np.empty(_BLOCK), np.empty(_BLOCK))
    s_ih, s_nu = np.empty(_BLOCK), np.empty(_BLOCK)
    # the step terms that depend on the speed only (lookahead in points, pursuit gain k_steer L / l_d, steering
    # bound and step), the step lengths, the rear-axle speed and states (x, y, conj heading)
    blk = np.empty((6, n, _BLOCK))
    ldp_b, kol_b, bnd_b, st_b, ds_b, v_b = blk[0], blk[1], blk[2], blk[3], blk[4], blk[5]
    res = np.empty((4, n, _BLOCK))
    rx_b, ry_b, rc_b, rs_b = res[0], res[1], res[2], res[3]
    # the block's outputs, [row, step, pair] in `Trajectories`' row order (the acceleration and tan(steer) are
    # states of the steps)
    fo = np.empty((12, n, _BLOCK))
    f_x, f_y, f_yaw, f_v, a_b, f_lat, rt_b, f_slip = fo[0], fo[1], fo[2], fo[3], fo[4], fo[5], fo[6], fo[7]
    f_cxx, f_cxy, f_cyy, f_road = fo[8], fo[9], fo[10], fo[11]
    # per pair: the speed and variance knots, the speed, acceleration and wheelbase terms, the running sums (a_*)
    kv, kvv = np.empty(6), np.empty(6)
    kv_b, kvar_b = np.empty((6, _BLOCK)), np.empty((6, _BLOCK))
    s_v, s_a, s_wl, s_kwb = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    p_lr, p_lrw, p_iw, p_y0 = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    p_sp, p_kr = np.empty(_BLOCK), np.empty(_BLOCK, np.int64)
    a_yaw, a_s, a_fin, a_top = np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK), np.empty(_BLOCK)
    last = n_points - 1
    for b0 in range(0, m, _BLOCK):
        nb = min(_BLOCK, m - b0)
        for e in range(nb):  # the block's start states
            i = b0 + e
            _speed_knots(v0, mean, i, kv)
            for j in range(6):
                kv_b[j, e] = kv[j]
            s_v[e] = v0[i]
            s_a[e] = _clip(accel[i], -max_accel, max_accel)
            s_wl[e] = wheelbase[i]
            s_kwb[e] = k_steer * wheelbase[i]
            s_qr[e], s_qi[e], s_cr[e], s_ci[e] = qr[i], qi[i], hcr[i], hci[i]
            s_f[e], s_td[e], s_ih[e], s_nu[e] = f[i], tan_d[i], inv_h[i], nu_c[i]
            rx_b[0, e], ry_b[0, e], rc_b[0, e], rs_b[0, e] = qr[i], qi[i], hcr[i], hci[i]
            p_lr[e] = rear_ratio * wheelbase[i]
            p_lrw[e] = p_lr[e] * inv_wb[i]
            p_iw[e] = inv_wb[i]
            p_y0[e] = yaw[i]
            p_kr[e] = krow[i] if with_road else 0
            _variance_knots(var, i, kvv)
            for j in range(6):
                kvar_b[j, e] = kvv[j]
        # the longitudinal loop (P control towards the speed target, the reference speed tau steps ahead
        # (`_Grid.speed_plan`), jerk- then accel-limited) and the step terms that depend on the speed only
        # (vectorised over the block's pairs: one division per step and pair, not a pass of its own)
        for k in range(n):
            jk = s_lo[k]
            w_a, w_b = s_wa[k], s_wb[k]
            for e in range(nb):
                vk = s_v[e]
                ak = s_a[e]
                v_b[k, e] = vk
                a_b[k, e] = ak
                wb = s_wl[e]
                if paper:  # the paper's fixed l_d and no lateral limits
                    ld_k, bnd, st = ld, np.inf, np.inf
                else:  # l_d = max(lookahead, lookahead_time v); |v^2 kappa| <= max_accel, |d(v^2 kappa)/dt| <= max_jerk
                    ld_k = _max(ld, ld_time * vk)
                    inv_v2 = 1.0 / _max(vk * vk, 1e-6)
                    bnd = _min(max_accel * wb * inv_v2, max_tan)
                    st = dj * wb * inv_v2
                ldp_b[k, e] = ld_k * s_ih[e]
                kol_b[k, e] = s_kwb[e] / ld_k
                bnd_b[k, e] = bnd
                st_b[k, e] = st
                tgt = w_a * kv_b[jk, e] + w_b * kv_b[jk + 1, e]
                tmp = (tgt - vk) * k_speed
                an = _clip(tmp, ak - dj, ak + dj)
                an = _clip(an, -max_accel, max_accel)
                vn = _max(an * dt + vk, 0.0)  # a standing vehicle stays put
                # distance of each step with the acceleration term: (v_k + v_k+1) dt / 2; the last column only
                # steers
                ds_b[k, e] = (vk + vn) * half_dt if k < n - 1 else vk * dt
                s_a[e] = an
                s_v[e] = vn
        for k in range(n):
            for e in range(nb):
                bnd, st = bnd_b[k, e], st_b[k, e]
                td = s_td[e]
                lo_b[e] = _max(td - st, -bnd)
                hi_b[e] = _min(td + st, bnd)
                # pure pursuit: goal point l_d ahead of the projection, in the body frame
                g = s_f[e] + ldp_b[k, e]
                if not g >= 0.0:  # fmax(g, 0): a NaN pair indexes point 0 and stays NaN, never out of range
                    g = 0.0
                j = int(_min(g, last_seg))  # trunc (g >= 0), the segment index
                frac_b[e] = g - j
                j_b[e] = j
            for e in range(nb):  # the gather of the goal point's segment
                i = b0 + e
                j = j_b[e]
                pr0, pi0 = _point(pts, nrm, own, row, nrow, shift, i, j)
                pr1, pi1 = _point(pts, nrm, own, row, nrow, shift, i, j + 1)
                pr_b[e], pi_b[e] = pr0, pi0
                sr_b[e], si_b[e] = pr1 - pr0, pi1 - pi0
            for e in range(nb):
                c_r, c_i = s_cr[e], s_ci[e]
                frac = frac_b[e]
                tr = (frac * sr_b[e] + pr_b[e]) - s_qr[e]  # g - i > 1: extrapolated past the path's end
                ti = (frac * si_b[e] + pi_b[e]) - s_qi[e]
                wr = tr * c_r - ti * c_i
                wi = tr * c_i + ti * c_r
                cmd = kol_b[k, e] * wi / np.sqrt(wr * wr + wi * wi)  # tan(steer) = L k_steer sin(err) / l_d
                td = _clip(cmd, lo_b[e], hi_b[e])
                s_td[e] = td
                rt_b[k, e] = td
            if k == n - 1:
                break
            for e in range(nb):
                # bicycle step along the mid-step heading; u is minus the half-step angle, so the series gives
                # conj(rot): (1 - u2 (1/2 - u2/24)) + i u (1 - u2/6)
                c_r, c_i = s_cr[e], s_ci[e]
                d = ds_b[k, e]
                u = d * s_nu[e] * s_td[e]
                u2 = u * u
                rr = 1.0 - (0.5 - u2 * (1.0 / 24.0)) * u2
                ri = u * (1.0 - u2 * (1.0 / 6.0))
                mr = c_r * rr - c_i * ri  # conj of the mid-step heading
                mi = c_r * ri + c_i * rr
                q_r = s_qr[e] + d * mr
                q_i = s_qi[e] + d * (-mi)
                c_r, c_i = mr * rr - mi * ri, mr * ri + mi * rr
                # progress: speed along the path direction at the goal point
                ih = s_ih[e]
                s_f[e] = s_f[e] + ((d * ih) * ih) * (mr * sr_b[e] - mi * si_b[e])
                s_qr[e], s_qi[e], s_cr[e], s_ci[e] = q_r, q_i, c_r, c_i
                rx_b[k + 1, e], ry_b[k + 1, e], rc_b[k + 1, e], rs_b[k + 1, e] = q_r, q_i, c_r, c_i
        # centre, heading, speeds, lateral terms, covariance, the road's own lateral demand and the checks from the
        # block's rear-axle states, step-major over its pairs (vectorised but for the curvature gather)
        for k in range(n):
            jv, wa_k, wb_k = v_lo[k], v_wa[k], v_wb[k]
            vt, cs = var_lat[k], cov_scale[k]
            # (short loops: each touches few arrays, so that the vectoriser's overlap checks stay few)
            for e in range(nb):
                f_x[k, e] = rx_b[k, e] + p_lr[e] * rc_b[k, e]
                f_y[k, e] = ry_b[k, e] + p_lr[e] * -rs_b[k, e]
            for e in range(nb):
                tn = rt_b[k, e]
                vk = v_b[k, e]
                slip = p_lrw[e] * tn
                f_v[k, e] = np.sqrt(slip * slip + 1.0) * vk  # the centre moves faster than the rear axle in a turn
                f_lat[k, e] = vk * vk * tn * p_iw[e]
                f_slip[k, e] = slip
            for e in range(nb):
                c, s = rc_b[k, e], -rs_b[k, e]  # |h| stays 1 to ~1e-9: the series' error is O(u^6) per step
                c2 = c * c
                s2 = 1.0 - c2
                vl = _variance_between(wa_k, wb_k, kvar_b[jv, e], kvar_b[jv + 1, e])
                f_cxx[k, e] = (c2 * vl + s2 * vt) * cs
                f_cxy[k, e] = (c * s * (vl - vt)) * cs
                f_cyy[k, e] = (s2 * vl + c2 * vt) * cs
            # the running sums: heading increments in time order (np.cumsum's sums), the distance travelled
            if k == 0:
                for e in range(nb):
                    f_yaw[0, e] = p_y0[e]
                    a_yaw[e] = 0.0
                    a_s[e] = 0.0
                    p_sp[e] = f_v[0, e]
                    j_b[e] = p_kr[e]
            else:
                for e in range(nb):
                    a_yaw[e] = a_yaw[e] + ds_b[k - 1, e] * rt_b[k - 1, e] * p_iw[e]
                    f_yaw[k, e] = a_yaw[e] + p_y0[e]
                dt_k = dts[k - 1]
                for e in range(nb):
                    sp = f_v[k, e]
                    a_s[e] = a_s[e] + 0.5 * (sp + p_sp[e]) * dt_k
                    p_sp[e] = sp
                    j_b[e] = p_kr[e] + _rint_index(a_s[e] * s_ih[e], last)
            for e in range(nb):  # the road's own lateral demand v^2 kappa(s) (paths start at the agent)
                f_road[k, e] = f_v[k, e] * f_v[k, e] * kappa[j_b[e]] if with_road else 0.0
            for e in range(nb):  # the row's checks (finite_rows') and the largest |lateral acceleration beyond
                fin = _nan_unless_finite(f_x[k, e], f_y[k, e], f_yaw[k, e], f_v[k, e], f_slip[k, e],  # the road's|
                                         f_lat[k, e], f_cxx[k, e], f_cxy[k, e], f_cyy[k, e])
                exc = abs(f_lat[k, e] - f_road[k, e])
                a_fin[e] = fin if k == 0 else a_fin[e] + fin
                a_top[e] = _max(0.0 if k == 0 else a_top[e], exc)  # (a NaN propagates)
        for r in range(12):  # into the outputs' [pair, step] rows, one row at a time (its block stays in L1)
            o_r, f_r = out[r], fo[r]
            for e in range(nb):
                for k in range(n):
                    o_r[b0 + e, k] = f_r[k, e]
        for e in range(nb):
            finite[b0 + e] = a_fin[e] == 0.0
            excess[b0 + e] = a_top[e]


@njit(inline='always')
def _nan_unless_finite(x, y, yaw, speed, tan_slip, lat_acc, cxx, cxy, cyy):
    """0.0 if the nine values are finite, else NaN: v - v is 0 for a finite v and NaN otherwise, and a NaN
    propagates through the sum (branch-free, independent subtractions)."""
    return ((((x - x) + (y - y)) + ((yaw - yaw) + (speed - speed)))
            + (((tan_slip - tan_slip) + (lat_acc - lat_acc)) + ((cxx - cxx) + (cxy - cxy)) + (cyy - cyy)))


@njit
def _finite_kernel(x, y, yaw, speed, tan_slip, lat_acc, cxx, cxy, cyy, ok):
    """ok[p]: every value of row p of the nine (m, T+1) arrays is finite."""
    for p in range(x.shape[0]):
        acc = 0.0
        for k in range(x.shape[1]):
            acc += _nan_unless_finite(x[p, k], y[p, k], yaw[p, k], speed[p, k], tan_slip[p, k], lat_acc[p, k],
                                      cxx[p, k], cxy[p, k], cyy[p, k])
        ok[p] = acc == 0.0


def finite_rows(traj: Trajectories) -> np.ndarray:
    """(m,) bool: every published or stored value of each row (x, y, yaw, speed, tan_slip, lat_acc and the
    covariances) is finite: the rollout's own check where it made the rows, else one compiled pass."""
    if traj.finite is not None:
        return traj.finite
    ok = np.empty(len(traj), np.bool_)
    _finite_kernel(traj.x, traj.y, traj.yaw, traj.speed, traj.tan_slip, traj.lat_acc, traj.cov_xx, traj.cov_xy,
                   traj.cov_yy, ok)
    return ok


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


def rollout(agents: AgentState, goals, mean: np.ndarray, var: np.ndarray, cfg: TrajectoryConfig, *,
            cov_scale: np.ndarray | None = None) -> Trajectories:
    """Trajectories of every goal of `goals` (a GoalSet: `.agent` index into agents, `.paths` the TargetPaths, read
    in place), each starting from the agent's current steering (initial_tan_steer), with the road's own lateral
    demand in `road_lat`, the covariances times `cov_scale` (T+1,) if given, and `finite` / `excess` set. Without
    the paths' curvature it is measured on them (path_curvature)."""
    idx = np.asarray(goals.agent, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= len(agents)):
        raise TrajectoryError(f'rollout: goal agent index out of range [0, {len(agents)})')
    paths: TargetPaths = goals.paths
    m = idx.size
    if m == 0:
        return rollout_pairs(*([np.zeros(0)] * 6), np.zeros((0, paths.n_points, 2)), mean, var, cfg)
    mean = np.asarray(mean, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    if mean.shape != (m, len(PROFILE_TIMES)) or var.shape != mean.shape or len(paths) != m:
        raise TrajectoryError(f'rollout: {len(paths)} paths, mean {mean.shape}, var {var.shape} for {m} pairs')
    if paths.n_points < 2:
        raise TrajectoryError(f'rollout: paths need >= 2 points, got {paths.n_points}')
    spacing = _paths_spacing(paths)
    if paths.kappa is None:
        dense = paths.dense()
        paths = TargetPaths.of_arrays(dense, path_curvature(dense, spacing, np.arange(paths.n_points)[None, :]
                                                            * spacing[:, None]))
    # the start state of every pair: only the fields the rollout reads are gathered
    speed = np.asarray(agents.speed, np.float64)[idx]
    wheelbase = _wheelbase(np.asarray(agents.length)[idx], cfg)
    yaw_rate = getattr(agents, 'yaw_rate', None)
    tan0 = initial_tan_steer(paths.kappa[paths.kappa_row], wheelbase, speed,
                             None if yaw_rate is None else np.asarray(yaw_rate)[idx])
    return _rollout_prepared(np.asarray(agents.x)[idx], np.asarray(agents.y)[idx], np.asarray(agents.yaw)[idx],
                             speed, np.asarray(agents.accel)[idx], wheelbase, paths, spacing, mean, var, cfg, tan0,
                             _grid(cfg), cov_scale)


def warm_kernels() -> None:
    """Compile (or load from the cache) the rollout, spacing, variance and finite-row kernels on a two-pair problem."""
    from flash_ros.config import TrajectoryConfig as _Cfg
    path = np.stack([np.stack([np.arange(30.0), np.zeros(30)], 1), np.stack([np.arange(30.0), np.ones(30)], 1)])
    for paper in (False, True):
        cfg = _Cfg(paper_exact=paper)
        rollout_pairs(np.zeros(2), np.zeros(2), np.zeros(2), np.full(2, 5.0), np.zeros(2), np.full(2, 4.5), path,
                      np.tile(np.arange(1.0, 6.0) * 5, (2, 1)), np.ones((2, 5)), cfg, kappa=np.zeros((2, 30)))
        rollout_pairs(np.zeros(2), np.zeros(2), np.zeros(2), np.full(2, 5.0), np.zeros(2), np.full(2, 4.5), path,
                      np.tile(np.arange(1.0, 6.0) * 5, (2, 1)), np.ones((2, 5)), cfg)
    _paths_spacing(TargetPaths.of_arrays(path))
    variance_along(np.ones((1, 5)), np.arange(3.0))
    z = np.zeros((1, 3))
    _finite_kernel(z, z, z, z, z, z, z, z, z, np.empty(1, np.bool_))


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
