"""The start state (core.history): wire velocity, causal acceleration and mean speeds; train/serve parity."""

import numpy as np
import pytest

from flash_ros.config import PredictorConfig
from flash_ros.data.leaders import with_leaders
from flash_ros.data.ngsim import frames, read_ngsim
from flash_ros.frame import MEAN_SPEED_WINDOWS
from flash_ros.learning.samples import track_state
from flash_ros.map.roadmap import RoadMap
from flash_ros.motion import history
from flash_ros.predictor import Predictor


def _history(t, x, y, i, k=history.HISTORY_LEN):
    """The node's (1, k) NaN-padded history of samples 0..i (oldest first)."""
    lo = max(0, i - k + 1)
    h = [np.full((1, k), np.nan) for _ in range(3)]
    for arr, src in zip(h, (t, x, y), strict=True):
        arr[0, k - (i - lo + 1):] = src[lo:i + 1]
    return h


def test_speed_and_heading_are_the_wire_velocity_and_acceleration_is_fitted_causally():
    t = 100.0 + np.arange(40) * 0.1
    v0, a0 = 12.0, -1.5
    s = v0 * (t - t[0]) + 0.5 * a0 * (t - t[0]) ** 2
    x, y = 3.0 + s * np.cos(0.2), 1.0 + s * np.sin(0.2)
    i = 30
    ht, hx, hy = _history(t, x, y, i)
    st = history.kinematics(ht, hx, hy, t[i], np.array([7.0]), np.array([1.0]), np.array([0.0]))
    assert st.speed[0] == pytest.approx(np.hypot(7.0, 1.0))  # the wire's, not a fit
    assert st.yaw[0] == pytest.approx(np.arctan2(1.0, 7.0))
    assert st.accel[0] == pytest.approx(a0 * np.cos(0.2 - np.arctan2(1.0, 7.0)), abs=1e-6)  # projected on the heading
    st2 = history.kinematics(ht, hx, hy, t[i], np.array([np.cos(0.2)]), np.array([np.sin(0.2)]), np.zeros(1))
    assert st2.accel[0] == pytest.approx(a0, abs=1e-6)  # exact on a quadratic
    # ...and only the span ACCEL_SPAN counts: samples older than that do not change it
    hx2 = hx.copy()
    old = (t[i] - ht[0]) > history.ACCEL_SPAN + 0.06
    hx2[0, old] += 40.0
    if old.any():
        assert history.kinematics(ht, hx2, hy, t[i], np.ones(1), np.zeros(1), np.zeros(1)).accel[0] == \
            pytest.approx(history.kinematics(ht, hx, hy, t[i], np.ones(1), np.zeros(1), np.zeros(1)).accel[0])
    # below MIN_HEADING_SPEED the heading is the object's yaw
    slow = history.kinematics(ht, hx, hy, t[i], np.array([0.1]), np.array([0.1]), np.array([0.3]))
    assert slow.yaw[0] == pytest.approx(0.3)


def test_repeated_and_missing_stamps_never_raise():
    ht = np.full((3, history.HISTORY_LEN), np.nan)
    hx, hy = np.zeros_like(ht), np.zeros_like(ht)
    ht[0, -3:] = 5.0  # three samples, one time: a singular fit
    ht[1, -2:] = (5.0, 5.1)
    ht[2, -6:] = (4.6, 4.7, 4.7, 4.8, 4.9, 5.0)  # one repeat among distinct times
    hx[2, -6:] = (0.0, 1.0, 1.0, 2.0, 3.0, 4.0)
    st = history.kinematics(ht, hx, hy, 5.0, np.ones(3), np.zeros(3), np.zeros(3))
    assert np.all(np.isfinite(st.accel)) and np.all(np.isfinite(st.mean_speed))
    assert st.accel[0] == 0.0 and st.accel[1] == 0.0
    assert st.accel[2] == pytest.approx(0.0, abs=1e-6)  # straight line at 10 m/s


def test_mean_speeds_are_displacements_over_each_window_at_any_rate():
    rng = np.random.default_rng(3)
    n = 45
    t = 100.0 + 0.1 * np.arange(n)
    x = np.cumsum(rng.uniform(0.3, 2.5, n))
    y = 0.05 * np.cumsum(rng.normal(size=n))
    fallback = np.array([-1.0])
    for i in (2, 10, 30):
        ms = history.mean_speeds(*_history(t, x, y, i), t[i], fallback)[0]
        if i == 2:
            assert (ms == -1.0).all()  # under 0.3 s of history: the wire speed stands in
        if i == 10:  # 1 s of history: the 2-s window is the mean over what there is
            assert ms[MEAN_SPEED_WINDOWS.index(2.0)] == pytest.approx(np.hypot(x[10] - x[0], y[10] - y[0]))
        if i == 30:
            assert ms[MEAN_SPEED_WINDOWS.index(1.0)] == pytest.approx(np.hypot(x[30] - x[20], y[30] - y[20]))
    # a 4 Hz history with jitter gives the mean speed of a constant-acceleration motion
    tj = 50.0 + np.cumsum(rng.uniform(0.2, 0.3, 12))
    v0, a0 = 10.0, 0.8
    s = v0 * (tj - tj[0]) + 0.5 * a0 * (tj - tj[0]) ** 2
    got = history.mean_speeds(tj[None], s[None], np.zeros((1, 12)), tj[-1], np.zeros(1))[0]
    for c, w in enumerate(MEAN_SPEED_WINDOWS):
        t0 = tj[-1] - tj[0] - w
        d = s[-1] - (v0 * t0 + 0.5 * a0 * t0 ** 2)
        assert got[c] == pytest.approx(d / w, abs=0.5 * a0 * 0.3 ** 2 / w)  # linear interpolation error bound


@pytest.mark.parametrize('vehicle', [104])
def test_train_serve_parity_on_one_real_track(shared_ngsim, vehicle):
    """The predictor's start state at every frame of one real track (with its reconstructed leader, as in a bag)
    equals what training computes for the same rows (`samples.track_state`)."""
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    roadmap = RoadMap.for_site('us101')
    rows = with_leaders(read_ngsim(path, site='us101'), path, roadmap).rows
    mine = rows['vehicle'] == vehicle
    lead = (rows['vehicle'] >= (1 << 24)) & ((rows['vehicle'] - (1 << 24)) // 256 == vehicle)
    track = rows[mine | lead]
    assert mine.sum() > 100 and lead.sum() > 50
    train = track_state(track)
    p = Predictor(PredictorConfig(site='us101'), roadmap=roadmap)
    checked = 0
    for f in frames(track):
        p.step(f)
        s = p.last_agents
        at = np.flatnonzero(track['t'] == f.stamp)
        at = at[np.argsort(track['vehicle'][at], kind='stable')]
        np.testing.assert_array_equal(track['vehicle'][at], s.id)
        np.testing.assert_allclose(s.speed, train.speed[at], rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.accel, train.accel[at], rtol=0, atol=1e-7)
        np.testing.assert_allclose(s.yaw, train.yaw[at], rtol=0, atol=1e-9)
        np.testing.assert_allclose(s.mean_speed, train.mean_speed[at], rtol=0, atol=1e-7)
        checked += s.id.size
    assert checked == track.size
