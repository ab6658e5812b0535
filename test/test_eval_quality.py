"""Feasibility counts and covariance calibration of the evaluator (flash_ros.evaluation.feasibility / calibration)."""

import numpy as np
import pytest

from flash_ros.evaluation import calibration as C
from flash_ros.evaluation.feasibility import KINDS, summary, violations
from flash_ros.motion.calibration import CalibrationError, load_scale, scale_on_grid

DT = 0.2
T = DT * np.arange(1, 26)


def line(speed, accel=0.0, heading=0.0):
    s = speed * T + 0.5 * accel * T ** 2
    return np.stack([s * np.cos(heading), s * np.sin(heading)], -1)


def test_smooth_motion_has_no_violations_in_any_direction():
    pts = np.stack([line(20.0), line(15.0, -3.0, 0.7), line(30.0, 2.0, -2.5)])
    counts, steps = violations(np.zeros((3, 2)), pts, np.ones((3, 25), bool), np.array([0.0, 0.7, -2.5]), DT)
    assert counts.sum() == 0
    np.testing.assert_array_equal(steps, [[24, 23]] * 3)


def test_hard_braking_and_a_lateral_jump_are_counted_in_their_own_columns():
    brake = line(20.0, -9.0)  # 9 m/s^2 > 8 along the heading, no jerk after the first sample
    brake = np.where(T[:, None] <= 2.0, brake, brake[9] + (T[:, None] - 2.0) * np.array([2.0, 0.0]))
    zig = line(20.0)
    zig[10:, 1] += 0.5  # a 0.5 m sideways step: lateral acceleration and jerk spikes
    counts, steps = violations(np.zeros((2, 2)), np.stack([brake, zig]), np.ones((2, 25), bool), np.zeros(2), DT)
    k = {n: i for i, n in enumerate(KINDS)}
    assert counts[0, k['lon_accel']] >= 8 and counts[0, k['lat_accel']] == 0 and counts[0, k['lat_jerk']] == 0
    assert counts[1, k['lat_accel']] >= 1 and counts[1, k['lat_jerk']] >= 1 and counts[1, k['lon_accel']] == 0
    s = summary(counts, steps)
    assert s['lon_accel']['trajectories'] == 1 and s['lat_jerk']['trajectories'] == 1
    assert s['share_trajectories_any'] == 1.0


def test_missing_points_are_not_judged():
    pts = line(20.0)[None].copy()
    valid = np.ones((1, 25), bool)
    valid[0, 12:] = False
    pts[0, 12:] = 1e6  # garbage behind the end of the track must not count
    counts, steps = violations(np.zeros((1, 2)), pts, valid, np.zeros(1), DT)
    assert counts.sum() == 0 and steps[0, 0] == 11 and steps[0, 1] == 10


def gaussian_errors(n, cov, seed=0):
    return np.random.default_rng(seed).multivariate_normal([0.0, 0.0], cov, size=(n, 5))


def test_coverage_of_a_right_covariance_is_nominal_and_the_fit_undoes_a_wrong_one():
    cov = np.array([[4.0, 1.0], [1.0, 0.5]])
    e = gaussian_errors(20000, cov)
    d2 = C.mahalanobis2(e, np.broadcast_to(cov, e.shape[:2] + (2, 2)))
    np.testing.assert_allclose(C.coverage(d2, C.Q95), 0.95, atol=0.01)
    np.testing.assert_allclose(C.coverage(d2, C.Q50), 0.50, atol=0.015)
    rel = C.reliability(d2)
    np.testing.assert_allclose(rel, np.repeat(C.LEVELS[:, None], 5, axis=1), atol=0.015)
    # covariance too small by 2.25 (sd by 1.5): under-coverage, and fit_scale finds the 1.5
    small = C.mahalanobis2(e, np.broadcast_to(cov / 2.25, e.shape[:2] + (2, 2)))
    assert (C.coverage(small, C.Q95) < 0.85).all()
    np.testing.assert_allclose(C.fit_scale(small), 1.5, rtol=0.03)
    # NaN (horizon not reached) is left out
    d2[:100, 4] = np.nan
    assert np.isfinite(C.coverage(d2, C.Q95)).all()


def test_mixture_region_of_one_goal_is_its_ellipse_and_a_second_goal_widens_it():
    n = 1500
    cov = np.array([[1.0, 0.0], [0.0, 0.25]])
    truth = gaussian_errors(n, cov, seed=2)
    mean = np.zeros((n, 1, 5, 2))
    covs = np.broadcast_to(cov, (n, 1, 5, 2, 2))
    inside = C.mixture_inside95(mean, covs, np.ones((n, 1)), np.ones((n, 1), bool), truth)
    np.testing.assert_allclose(np.nanmean(inside, axis=0), 0.95, atol=0.025)
    # a second goal 10 m away takes 30 % of the mass: the 95 % region now covers both, less of the first
    mean2 = np.concatenate([mean, mean + np.array([10.0, 0.0])], axis=1)
    covs2 = np.broadcast_to(cov, (n, 2, 5, 2, 2))
    inside2 = C.mixture_inside95(mean2, covs2, np.tile([0.7, 0.3], (n, 1)), np.ones((n, 2), bool), truth)
    assert 0.90 < np.nanmean(inside2) < np.nanmean(inside) + 0.02
    # the truth at the second goal is inside too
    far = C.mixture_inside95(mean2, covs2, np.tile([0.7, 0.3], (n, 1)), np.ones((n, 2), bool),
                             truth + np.array([10.0, 0.0]))
    assert np.nanmean(far) > 0.85


def test_calibration_file_is_read_and_checked(tmp_path):
    assert load_scale(tmp_path) is None
    (tmp_path / 'calibration.json').write_text('{"cov_scale": [1.2, 1.1, 1.1, 1.0, 1.0]}')
    s = load_scale(tmp_path)
    np.testing.assert_allclose(scale_on_grid(s, np.array([0.0, 1.0, 1.5, 5.0, 6.0])),
                               np.array([1.2, 1.2, 1.15, 1.0, 1.0]) ** 2)
    (tmp_path / 'calibration.json').write_text('{"cov_scale": [1.2, -1, 1, 1, 1]}')
    with pytest.raises(CalibrationError, match='5 positive numbers'):
        load_scale(tmp_path)


def test_predictor_scales_the_flash_covariances_by_the_calibration_file(tmp_path):
    from flash_ros.config import PredictorConfig
    from flash_ros.frame import Frame, empty_objects
    from flash_ros.predictor import Predictor
    from flash_ros.profiles.experts import BUNDLED_DIR
    for f in BUNDLED_DIR.iterdir():
        if f.name != 'calibration.json':
            (tmp_path / f.name).symlink_to(f)
    (tmp_path / 'calibration.json').write_text('{"cov_scale": [2.0, 2.0, 2.0, 2.0, 2.0]}')
    o = empty_objects(1)
    o['id'], o['x'], o['y'], o['vx'], o['length'], o['width'], o['class'] = 3, 50.0, -5.5, 15.0, 4.5, 1.8, 2
    tabs = []
    for calibrated in (False, True):
        cfg = PredictorConfig(site='us101', model_dir=str(tmp_path))
        cfg.trajectory.calibrated = calibrated
        tabs.append(Predictor(cfg).step(Frame(1.0, o)).table)
    np.testing.assert_array_equal(tabs[0]['x'], tabs[1]['x'])
    for k in ('cov_xx', 'cov_xy', 'cov_yy'):
        np.testing.assert_allclose(tabs[1][k], 4.0 * tabs[0][k], rtol=1e-5)
