"""`kinematics.smoothed_positions`: the source-style smoothing of the training copies (not causal, training only)."""

import numpy as np
import pytest

from flash_ros.data.kinematics import derive_kinematics, smoothed_positions
from flash_ros.data.ngsim import TRACK_DTYPE


def _track(vehicle: int, n: int, x0: float, v: float, lateral: float = 0.0, noise: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    rows = np.zeros(n, TRACK_DTYPE)
    rows['vehicle'], rows['frame'] = vehicle, np.arange(1, n + 1)
    rows['t'] = 0.1 * np.arange(n)
    rows['length'], rows['width'] = 4.5, 1.8
    fx = x0 + v * rows['t'] + rng.normal(0, noise, n)
    fy = lateral * rows['t'] + rng.normal(0, noise, n)
    return rows, fx, fy


def _rows(*tracks):
    rows = np.concatenate([t[0] for t in tracks])
    derive_kinematics(rows, np.concatenate([t[1] for t in tracks]), np.concatenate([t[2] for t in tracks]))
    return rows


def test_constant_velocity_motion_stays_as_recorded_to_the_segment_ends():
    rows = _rows(_track(1, 80, 0.0, 12.0, lateral=0.3), _track(2, 5, 50.0, 20.0))
    for k in (7, 21):
        out = smoothed_positions(rows, k)
        for name in ('x', 'y', 'vx', 'vy', 'speed', 'yaw'):
            np.testing.assert_allclose(out[name], rows[name], atol=1e-9, err_msg=f'{name}, {k} frames')
        np.testing.assert_array_equal(out['vehicle'], rows['vehicle'])


def test_noise_is_averaged_out_and_the_input_is_left_alone():
    rows = _rows(_track(1, 200, 0.0, 10.0, noise=0.05, seed=1), _track(2, 150, 30.0, 15.0, noise=0.05, seed=2))
    before = rows.copy()
    out = smoothed_positions(rows, 7)
    np.testing.assert_array_equal(rows, before)
    seg = rows['vehicle'] == 1
    rough = np.sqrt(np.mean(np.diff(rows['x'][seg], 2) ** 2))
    smooth = np.sqrt(np.mean(np.diff(out['x'][seg], 2) ** 2))
    assert smooth < rough / 5
    # one vehicle's positions never leak into the other's (each segment on its own)
    assert np.all(np.abs(out['x'][~seg] - (30.0 + 15.0 * rows['t'][~seg] - 2.25)) < 0.2)


def test_the_window_must_be_odd_and_positive():
    rows = _rows(_track(1, 20, 0.0, 10.0))
    for bad in (0, 4, -3):
        with pytest.raises(ValueError, match='odd'):
            smoothed_positions(rows, bad)
    np.testing.assert_allclose(smoothed_positions(rows, 1)['x'], rows['x'], atol=1e-12)
