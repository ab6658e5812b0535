"""Pure-pursuit rollout: limits (hypothesis), path following, covariance, baselines."""

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flash_ros.config import TrajectoryConfig
from flash_ros.frame import AgentState, TargetPaths
from flash_ros.motion.trajectory import (
    Trajectories,
    TrajectoryError,
    rollout,
    rollout_pairs,
    straight_rollout,
    time_grid,
)

CFG = TrajectoryConfig()


def straight_paths(m, offsets, n_pts=221, spacing=1.0, heading=0.0):
    s = np.arange(n_pts) * spacing
    c, sn = np.cos(heading), np.sin(heading)
    path = np.empty((m, n_pts, 2))
    path[:, :, 0] = s * c - np.asarray(offsets)[:, None] * sn
    path[:, :, 1] = s * sn + np.asarray(offsets)[:, None] * c
    return path


def run(speed, offsets, accel=0.0, yaw=0.0, length=4.5, mean=None, var=None, cfg=CFG, path=None):
    m = len(offsets)
    speed = np.broadcast_to(np.asarray(speed, float), (m,)).copy()
    if mean is None:
        mean = speed[:, None] * np.arange(1, 6)
    if var is None:
        var = np.tile([0.5, 2.0, 4.0, 8.0, 12.0], (m, 1))
    path = straight_paths(m, offsets) if path is None else path
    z = np.zeros(m)
    return rollout_pairs(z, z, z + yaw, speed, z + accel, z + length, path, mean, var, cfg)


def test_straight_path_is_followed_at_the_profile_speed():
    tr = run([15.0, 25.0], [0.0, 0.0])
    assert np.abs(tr.y).max() < 1e-9
    assert np.abs(tr.yaw).max() < 1e-9
    # constant-velocity profile from the current speed: no acceleration, distance v t
    np.testing.assert_allclose(tr.x[:, -1], [15.0 * 5, 25.0 * 5], rtol=1e-6)
    np.testing.assert_allclose(tr.speed, np.array([[15.0], [25.0]]) * np.ones_like(tr.speed), rtol=1e-9)


def test_profile_distances_are_tracked():
    # decelerate from 20 m/s to about 10 m/s over 5 s: the speed loop follows the profile
    mean = np.array([[19.0, 36.0, 51.0, 64.0, 75.0]])
    tr = run([20.0], [0.0], mean=mean)
    assert tr.x[0, -1] == pytest.approx(75.0, abs=3.0)
    assert tr.speed[0, -1] < 12.0


@pytest.mark.parametrize('speed', [5.0, 15.0, 30.0])
def test_lane_change_settles_on_the_target_lane(speed):
    tr = run([speed], [3.7])
    assert tr.y[0, -1] == pytest.approx(3.7, abs=0.3)
    assert tr.y[0].max() < 3.7 + 0.5  # no large overshoot
    assert tr.y[0, 5] < 1.0  # it takes time: not a jump
    assert np.abs(tr.lat_acc).max() <= CFG.max_accel + 1e-9


def test_curved_path_is_followed():
    radius = 300.0
    s = np.arange(400) * 1.0
    path = np.stack([radius * np.sin(s / radius), radius * (1 - np.cos(s / radius))], axis=-1)[None]
    tr = run([20.0], [0.0], path=path)
    r = np.hypot(tr.x[0], tr.y[0] - radius)
    assert np.abs(r - radius).max() < 0.5
    # steady-state lateral acceleration of a circle: v^2 / R
    assert tr.lat_acc[0, -1] == pytest.approx(20.0 ** 2 / radius, rel=0.15)


@settings(max_examples=60, deadline=None)
@given(
    speed=st.floats(0.0, 40.0), accel=st.floats(-9.0, 9.0), offset=st.floats(-5.0, 5.0),
    yaw=st.floats(-0.4, 0.4), length=st.floats(0.0, 25.0),
    incr=st.lists(st.floats(0.0, 45.0), min_size=5, max_size=5),
)
def test_limits_are_never_exceeded(speed, accel, offset, yaw, length, incr):
    mean = np.cumsum(incr)[None]
    tr = run([speed], [offset], accel=accel, yaw=yaw, length=length, mean=mean)
    dt = CFG.dt
    assert np.isfinite(tr.x).all() and np.isfinite(tr.y).all()
    assert np.abs(tr.accel).max() <= CFG.max_accel + 1e-9
    assert np.abs(np.diff(tr.accel, axis=1)).max() / dt <= CFG.max_jerk + 1e-6
    assert np.abs(tr.steer).max() <= CFG.max_steer + 1e-9
    assert np.abs(tr.lat_acc).max() <= CFG.max_accel + 1e-6
    assert tr.speed.min() >= 0.0


def test_covariance_is_along_and_across_the_heading():
    var = np.array([[1.0, 4.0, 9.0, 16.0, 25.0]])
    tr = run([10.0], [0.0], var=var)
    t = time_grid(CFG)
    k1 = int(round(1.0 / CFG.dt))
    assert tr.cov_xx[0, k1] == pytest.approx(1.0)
    assert tr.cov_yy[0, k1] == pytest.approx((CFG.lateral_sigma0 + CFG.lateral_sigma_rate * t[k1]) ** 2)
    assert abs(tr.cov_xy[0, k1]) < 1e-12
    # rotated road: the same covariance rotated by 90 degrees
    path = straight_paths(1, [0.0], heading=np.pi / 2)
    tr2 = run([10.0], [0.0], var=var, yaw=np.pi / 2, path=path)
    assert tr2.cov_yy[0, k1] == pytest.approx(1.0, abs=1e-9)
    cov = tr2.cov
    assert cov.shape == (1, len(t), 2, 2)
    assert (np.linalg.eigvalsh(cov[0]) >= -1e-12).all()


def test_trailing_nan_padding_is_extended():
    full = straight_paths(1, [1.0])
    padded = full.copy()
    padded[0, 120:] = np.nan
    a = run([12.0], [1.0], path=full)
    b = run([12.0], [1.0], path=padded)
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)
    np.testing.assert_allclose(a.y, b.y, atol=1e-9)


def test_bad_inputs_raise_with_a_reason():
    with pytest.raises(TrajectoryError, match='path must be'):
        rollout_pairs(*([np.zeros(1)] * 6), np.zeros((1, 5)), np.zeros((1, 5)), np.ones((1, 5)), CFG)
    with pytest.raises(TrajectoryError, match='mean and var'):
        run([10.0], [0.0], mean=np.zeros((1, 4)))
    bad = straight_paths(1, [0.0])
    bad[0, 1] = bad[0, 0]
    with pytest.raises(TrajectoryError, match='repeated points'):
        run([10.0], [0.0], path=bad)


def test_empty_rollout():
    tr = rollout_pairs(*([np.zeros(0)] * 6), np.zeros((0, 10, 2)), np.zeros((0, 5)), np.zeros((0, 5)), CFG)
    assert tr.x.shape == (0, len(time_grid(CFG)))


def test_straight_rollout_is_exact_constant_velocity():
    agents = AgentState(id=np.array([1, 2], np.uint32), x=np.array([0.0, 10.0]), y=np.array([0.0, -3.0]),
                        yaw=np.array([0.0, 0.3]), speed=np.array([10.0, 20.0]), accel=np.zeros(2),
                        length=np.full(2, 4.5), width=np.full(2, 1.8), cls=np.full(2, 2, np.uint8),
                        lane=np.full(2, -1))
    t = time_grid(CFG)
    mean = agents.speed[:, None] * np.arange(1, 6)
    tr = straight_rollout(agents, mean, np.ones((2, 5)), CFG)
    np.testing.assert_allclose(tr.x, agents.x[:, None] + agents.speed[:, None] * t * np.cos(agents.yaw[:, None]))
    np.testing.assert_allclose(tr.y, agents.y[:, None] + agents.speed[:, None] * t * np.sin(agents.yaw[:, None]))


PAPER = TrajectoryConfig(paper_exact=True)


@pytest.mark.parametrize('speed', [10.0, 15.0, 20.0, 25.0, 30.0, 35.0])
def test_paper_mode_lane_change_is_stable_without_overshoot(speed):
    """Paper mode (fixed 10 m lookahead, no lateral caps) on a straight 3.7-m lane change: it reaches the target
    lane, never crosses out of it (its outer edge is 3.7 + 1.85 m) and does not swing back over the start lane."""
    tr = run([speed], [3.7], cfg=PAPER)
    y = tr.y[0]
    assert y.max() < 3.7 + 0.5
    assert y.max() < 3.7 + 1.85
    reached = np.flatnonzero(y > 3.7 - 0.1)
    assert reached.size and tr.t[reached[0]] < 4.0
    assert y[reached[0]:].min() > 3.7 - 0.3  # once there it stays (no oscillation back towards the start lane)
    assert y[-1] == pytest.approx(3.7, abs=0.05)
    assert abs(tr.yaw[0, -1]) < 0.01
    # no lateral cap: at highway speed the fixed 10 m lookahead asks for more than the default 6 m/s^2 limit
    if speed >= 20.0:
        assert np.abs(tr.lat_acc).max() > CFG.max_accel


def test_paper_mode_ignores_the_adaptive_lookahead():
    a = run([25.0], [3.7], cfg=TrajectoryConfig(paper_exact=True, lookahead_time=0.0))
    b = run([25.0], [3.7], cfg=TrajectoryConfig(paper_exact=True, lookahead_time=3.0))
    np.testing.assert_array_equal(a.y, b.y)
    c = run([25.0], [3.7], cfg=TrajectoryConfig(paper_exact=False, lookahead_time=3.0))
    assert np.abs(c.y - a.y).max() > 0.5


def test_position_integrates_the_acceleration_term():
    """Each step advances (v_k + v_k+1) dt / 2 = v dt + a dt^2 / 2 along a straight path, not v_k dt."""
    mean = np.array([[12.0, 28.0, 48.0, 72.0, 100.0]])  # accelerating from 10 m/s
    tr = run([10.0], [0.0], mean=mean)
    v = tr.speed[0]
    step = np.diff(tr.x[0])
    np.testing.assert_allclose(step, 0.5 * (v[:-1] + v[1:]) * CFG.dt, rtol=1e-9, atol=1e-12)
    assert np.abs(step - v[:-1] * CFG.dt).max() > 1e-3


def _agents(m, speed):
    z = np.zeros(m)
    return AgentState(id=np.arange(m, dtype=np.uint32), x=z + 0.3, y=z - 0.2, yaw=z + 0.01, speed=z + speed,
                      accel=z, length=z + 4.5, width=z + 1.8, cls=np.zeros(m, np.uint8), lane=np.zeros(m, np.int64))


def _curved_table(n=600, h=1.0):
    """One route table of a 300 m radius arc, its left normals and curvature, as the goal tables hold them."""
    a = np.arange(n) * h / 300.0
    pts = np.stack([300.0 * np.sin(a), 300.0 * (1.0 - np.cos(a))], 1)
    nrm = np.stack([-np.sin(a), np.cos(a)], 1)
    return pts, nrm, np.full(n, 1.0 / 300.0)


def test_paths_read_in_place_equal_the_same_paths_as_arrays():
    """A plain run, a shifted run and a path of its own, read from the tables, give the rollout the arrays do."""
    pts, nrm, kap = _curved_table()
    p = 221
    own = straight_paths(1, [0.5], n_pts=p)
    paths = TargetPaths(points=pts, normals=nrm, own=own, row=np.array([3, 40, -1]), normal_row=np.array([3, 40, 0]),
                        shift=np.array([0.0, -1.5, 0.0]), n_points=p, kappa=kap, kappa_row=np.array([3, 40, 0]))
    dense = paths.dense()
    np.testing.assert_array_equal(dense[1], pts[40:40 + p] + (-1.5) * nrm[40:40 + p])
    np.testing.assert_array_equal(dense[2], own[0])
    mean, var = 25.0 * np.tile(np.arange(1.0, 6.0), (3, 1)), np.ones((3, 5))
    agents = _agents(3, 25.0)
    in_place = rollout(agents, SimpleNamespace(agent=np.arange(3), paths=paths), mean, var, CFG)
    as_arrays = TargetPaths.of_arrays(dense, paths.dense_kappa())
    arrays = rollout(agents, SimpleNamespace(agent=np.arange(3), paths=as_arrays), mean, var, CFG)
    for name in Trajectories.FIELDS:
        np.testing.assert_array_equal(getattr(in_place, name), getattr(arrays, name), err_msg=name)
    assert in_place.road_lat[0, 1:].min() > 0.0  # the arc's curvature reached the rollout


def test_rollout_checks_its_rows_and_scales_the_covariances():
    """`finite` marks the row with a non-finite profile only; `excess` is max |lat_acc - road_lat|; `cov_scale`
    multiplies the covariances step by step and nothing else."""
    pts, nrm, kap = _curved_table()
    paths = TargetPaths(points=pts, normals=nrm, own=np.zeros((0, 221, 2)), row=np.array([0, 10, 20]),
                        normal_row=np.array([0, 10, 20]), shift=np.array([0.0, 1.0, -2.0]), n_points=221, kappa=kap,
                        kappa_row=np.array([0, 10, 20]))
    goals = SimpleNamespace(agent=np.arange(3), paths=paths)
    mean, var = 20.0 * np.tile(np.arange(1.0, 6.0), (3, 1)), np.ones((3, 5))
    mean[1, 3] = np.nan
    agents = _agents(3, 20.0)
    plain = rollout(agents, goals, mean, var, CFG)
    scale = np.linspace(0.5, 2.0, len(plain.t))
    scaled = rollout(agents, goals, mean, var, CFG, cov_scale=scale)
    np.testing.assert_array_equal(plain.finite, [True, False, True])
    ok = plain.finite
    np.testing.assert_array_equal(plain.excess[ok], np.abs(plain.lat_acc - plain.road_lat).max(axis=1)[ok])
    for name in ('cov_xx', 'cov_xy', 'cov_yy'):
        np.testing.assert_array_equal(getattr(scaled, name)[ok], getattr(plain, name)[ok] * scale)
    np.testing.assert_array_equal(scaled.x[ok], plain.x[ok])


def test_two_knot_plans_interpolate_as_np_interp():
    """The rollout's speed targets and variances come from two-knot plans (`_Grid`): the same values as np.interp
    of the knots at the grid's times (held outside), for any knot values; the variance floored at 0."""
    from flash_ros.motion.trajectory import VARIANCE_KNOTS, _two_knot_plan, variance_along

    rng = np.random.default_rng(3)
    t = np.arange(0, 6.05, 0.1)  # past the last knot too
    for knots in (VARIANCE_KNOTS, np.array([0.0, 0.5, 1.5, 2.5, 3.5, 4.5])):
        lo, wa, wb = _two_knot_plan(t, knots)
        values = rng.normal(size=(50, knots.size))
        got = wa * values[:, lo] + wb * values[:, lo + 1]
        want = np.stack([np.interp(t, knots, v) for v in values])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    var = rng.uniform(-0.5, 4.0, size=(20, 5))  # a negative variance is floored at 0
    want = np.maximum(np.stack([np.interp(t, VARIANCE_KNOTS, np.r_[0.0, v]) for v in var]), 0.0)
    np.testing.assert_allclose(variance_along(var, t), want, rtol=0, atol=1e-12)
    assert (variance_along(var, t)[:, 0] == 0.0).all()
