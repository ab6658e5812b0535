"""Feature extraction on a real frame of the committed replica sample (simulated US-101 traffic)."""

import numpy as np
import pytest

from flash_ros.config import FeatureConfig, GoalConfig
from flash_ros.core.frame import AgentState, GoalType
from flash_ros.data.ngsim import frame_groups, read_ngsim
from flash_ros.map.goals import extract_goals
from flash_ros.map.roadmap import RoadMap
from flash_ros.profiles.features import (
    box_corners,
    box_distance,
    causal_kinematics,
    causal_track_kinematics,
    causal_track_mean_speeds,
    lane_lines,
    mean_speeds,
    neighbours,
    profile_inputs,
)
from flash_ros.profiles.layout import (
    FRONT_START,
    MEAN_SPEED_WINDOWS,
    N_EGO,
    N_FRONT,
    N_SIDE,
    SIDE_FIELDS,
    SIDE_START,
    expert_index,
    expert_spec,
)
from flash_ros.profiles.samples import track_kinematics


@pytest.fixture(scope='module')
def scene(shared_ngsim):
    rows = read_ngsim(shared_ngsim / 'replica' / 'sample-us101-0750am-0752am.txt.gz', site='us101').rows
    roadmap = RoadMap.for_site('us101')
    speed, accel, yaw = track_kinematics(rows)
    order, starts = frame_groups(rows)
    ends = np.r_[starts[1:], order.size]
    # a busy frame in the middle of the sample
    g = int(np.argmax((ends - starts) * (np.arange(starts.size) > starts.size // 2)))
    members = order[starts[g]:ends[g]]
    agents = AgentState(id=rows['vehicle'][members].astype(np.uint32), x=rows['x'][members], y=rows['y'][members],
                        yaw=yaw[members], speed=speed[members], accel=accel[members],
                        length=rows['length'][members].astype(float), width=rows['width'][members].astype(float),
                        cls=rows['cls'][members], lane=roadmap.lane_at(rows['x'][members], rows['y'][members],
                                                                        yaw[members]))
    goals = extract_goals(roadmap, agents, GoalConfig())
    return roadmap, agents, goals


def test_front_agents_are_ahead_in_the_followed_lane_and_nearest_first(scene):
    roadmap, agents, goals = scene
    cfg = FeatureConfig()
    nb = neighbours(agents, goals, roadmap, cfg)
    inputs = profile_inputs(agents, goals, roadmap, cfg)
    reach = lane_lines(roadmap)
    assert len(agents) > 50 and len(goals) > len(agents)
    checked = 0
    for r in range(len(goals)):
        a = goals.agent[r]
        followed = agents.lane[a] if nb.change[r] else goals.lane[r]
        heading = np.array([np.cos(agents.yaw[a]), np.sin(agents.yaw[a])])
        # brute force: every other agent within the radius, ahead, on the followed lane's line
        cand = []
        for j in range(len(agents)):
            rel = np.array([agents.x[j] - agents.x[a], agents.y[j] - agents.y[a]])
            if j == a or np.hypot(*rel) > cfg.radius or agents.lane[j] < 0 or followed < 0:
                continue
            if rel @ heading > 0 and reach[followed, agents.lane[j]]:
                cand.append((rel @ heading, j))
        cand.sort()
        want = [j for _, j in cand[:3]]
        got = list(nb.front[r][nb.front_valid[r]])
        assert got == want, f'row {r}'
        assert inputs.n_front[r] == len(want)
        for k, j in enumerate(want):
            lon = (agents.x[j] - agents.x[a]) * heading[0] + (agents.y[j] - agents.y[a]) * heading[1]
            gap = inputs.x[r, FRONT_START + k * N_FRONT + 3]
            assert lon > 0
            assert gap == pytest.approx(lon - 0.5 * (agents.length[a] + agents.length[j]), abs=1e-3)
            assert inputs.x[r, FRONT_START + k * N_FRONT] == pytest.approx(agents.speed[j], abs=1e-4)
            checked += 1
    assert checked > 100


def test_side_agents_are_in_the_target_lane_and_routing_matches_counts(scene):
    roadmap, agents, goals = scene
    nb = neighbours(agents, goals, roadmap)
    inputs = profile_inputs(agents, goals, roadmap)
    reach = lane_lines(roadmap)
    is_change = np.isin(goals.goal_type, (GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT))
    assert is_change.sum() > 20
    assert np.all(inputs.change[is_change])
    assert not np.any(inputs.change[np.isin(goals.goal_type, (GoalType.FOLLOW_LANE, GoalType.FOLLOW_OFFSET))])
    np.testing.assert_array_equal(inputs.expert, expert_index(inputs.change, inputs.n_front, inputs.n_side))
    sides = 0
    for r in np.flatnonzero(inputs.change):
        a = goals.agent[r]
        side = nb.side[r][nb.side_valid[r]]
        assert inputs.n_side[r] == len(side)
        for k, j in enumerate(side):
            assert reach[goals.lane[r], agents.lane[j]], f'row {r}: side agent {j} not in the target lane'
            lon = (agents.x[j] - agents.x[a]) * np.cos(agents.yaw[a]) + (agents.y[j] - agents.y[a]) * np.sin(
                agents.yaw[a])
            assert inputs.x[r, SIDE_START + k * N_SIDE] == (1.0 if lon >= 0 else -1.0)
            # which neighbouring side (paper): left for a change to the left, right for a change to the right
            left = inputs.x[r, SIDE_START + k * N_SIDE + SIDE_FIELDS.index('left')]
            want = {GoalType.CHANGE_LEFT: 1.0, GoalType.CHANGE_RIGHT: -1.0}.get(int(goals.goal_type[r]))
            if want is None:  # ENTER / EXIT: the side of the offset across the heading
                want = 1.0 if -(agents.x[j] - agents.x[a]) * np.sin(agents.yaw[a]) + (agents.y[j] - agents.y[a]) * \
                    np.cos(agents.yaw[a]) >= 0 else -1.0
            assert left == want, f'row {r}: side agent {j} on side {left}, goal type {goals.goal_type[r]}'
            sides += 1
        spec = expert_spec(int(inputs.expert[r]))
        assert spec.change and spec.n_front == inputs.n_front[r] and spec.n_side == inputs.n_side[r]
    assert sides > 20
    # follow rows have no side features at all
    follow = ~inputs.change
    assert np.all(inputs.x[follow, SIDE_START:] == 0)
    assert np.all(inputs.n_side[follow] == 0)


def test_box_distance_matches_dense_boundary_sampling():
    rng = np.random.default_rng(3)
    k = 60
    pa_ = [rng.uniform(-5, 5, k), rng.uniform(-5, 5, k), rng.uniform(-3, 3, k), rng.uniform(2, 6, k),
           rng.uniform(1, 2.5, k)]
    pb_ = [rng.uniform(-5, 5, k), rng.uniform(-5, 5, k), rng.uniform(-3, 3, k), rng.uniform(2, 6, k),
           rng.uniform(1, 2.5, k)]
    got = box_distance(*pa_, *pb_)
    a, b = box_corners(*pa_), box_corners(*pb_)
    t = np.linspace(0, 1, 200)[:, None]

    def boundary(c):
        return np.concatenate([c[i] + t * (c[(i + 1) % 4] - c[i]) for i in range(4)])

    def inside(p, c):
        e = np.roll(c, -1, axis=0) - c
        cross = e[:, 0] * (p[:, None, 1] - c[:, 1]) - e[:, 1] * (p[:, None, 0] - c[:, 0])
        return (cross >= -1e-9).all(axis=1)

    for i in range(k):
        pa, pb = boundary(a[i]), boundary(b[i])
        overlap = inside(pa, b[i]).any() or inside(pb, a[i]).any()
        want = 0.0 if overlap else np.linalg.norm(pa[:, None] - pb[None], axis=-1).min()
        assert got[i] == pytest.approx(want, abs=0.05), f'pair {i}'
    assert (got == 0).any() and (got > 0).any()


def test_causal_kinematics_recovers_constant_acceleration_and_ignores_the_future():
    t = np.arange(60) * 0.1
    v0, a0 = 12.0, -1.5
    x = 3.0 + v0 * t + 0.5 * a0 * t * t
    y = 0.2 * x  # straight line at an angle
    heading = np.arctan2(0.2, 1.0)
    start, length = np.array([0]), np.array([60])
    speed, accel, yaw = causal_track_kinematics(x, y, start, length, np.zeros(60))
    s = np.hypot(1.0, 0.2)
    np.testing.assert_allclose(speed[25:], (v0 + a0 * t[25:]) * s, atol=1e-6)
    np.testing.assert_allclose(accel[25:], a0 * s, atol=1e-6)
    np.testing.assert_allclose(yaw[25:], heading, atol=1e-9)
    # the vectorised track version equals the per-agent history version, and the future does not matter
    i = 40
    hx, hy = x[i - 20:i + 1][None], y[i - 20:i + 1][None]
    sp, ac, _ = causal_kinematics(hx, hy)
    assert sp[0] == pytest.approx(speed[i]) and ac[0] == pytest.approx(accel[i])
    x2 = x.copy()
    x2[i + 1:] += 50.0
    speed2, accel2, _ = causal_track_kinematics(x2, y, start, length, np.zeros(60))
    assert speed2[i] == speed[i] and accel2[i] == accel[i]
    # short history (a new track): NaN-padded rows use what they have
    hx = np.full((1, 21), np.nan)
    hx[0, -5:] = x[:5]
    hy = np.full((1, 21), np.nan)
    hy[0, -5:] = y[:5]
    sp, _, _ = causal_kinematics(hx, hy)
    assert sp[0] == pytest.approx(speed[4], rel=1e-9)


def _history(t, x, y, i, k=21):
    """The node's (1, k) NaN-padded history of samples 0..i (oldest first)."""
    lo = max(0, i - k + 1)
    h = [np.full((1, k), np.nan) for _ in range(3)]
    for arr, src in zip(h, (t, x, y), strict=True):
        arr[0, k - (i - lo + 1):] = src[lo:i + 1]
    return h


def test_mean_speeds_node_history_equals_track_version_and_handles_short_and_irregular_histories():
    rng = np.random.default_rng(3)
    n = 45
    t = 100.0 + 0.1 * np.arange(n)
    x = np.cumsum(rng.uniform(0.3, 2.5, n))  # a jerky real-like speed trace
    y = 0.05 * np.cumsum(rng.normal(size=n))
    fallback = np.full(n, -1.0)
    track = causal_track_mean_speeds(x, y, np.array([0]), np.array([n]), fallback)
    for i in range(n):
        ht, hx, hy = _history(t, x, y, i)
        np.testing.assert_allclose(mean_speeds(ht, hx, hy, t[i], fallback[:1])[0], track[i], atol=1e-9)
    # by hand: the 1-s window at sample 30 is the straight displacement from sample 20 over 1 s
    assert track[30, MEAN_SPEED_WINDOWS.index(1.0)] == pytest.approx(np.hypot(x[30] - x[20], y[30] - y[20]))
    # fewer than 0.3 s of history: the fitted speed stands in; 0.3-2 s: the mean over what there is
    assert (track[:3] == -1.0).all()
    assert track[10, MEAN_SPEED_WINDOWS.index(2.0)] == pytest.approx(np.hypot(x[10] - x[0], y[10] - y[0]) / 1.0)
    # a 4 Hz history with jitter gives the exact mean speed of a constant-acceleration motion
    tj = 50.0 + np.cumsum(rng.uniform(0.2, 0.3, 12))
    v0, a0 = 10.0, 0.8
    s = v0 * (tj - tj[0]) + 0.5 * a0 * (tj - tj[0]) ** 2
    got = mean_speeds(tj[None], s[None], np.zeros((1, 12)), tj[-1], np.zeros(1))[0]
    for c, w in enumerate(MEAN_SPEED_WINDOWS):
        t0 = tj[-1] - tj[0] - w
        d = s[-1] - (v0 * t0 + 0.5 * a0 * t0 ** 2)
        assert got[c] == pytest.approx(d / w, abs=0.5 * a0 * 0.3 ** 2 / w)  # linear interpolation error bound


def test_ego_block_carries_the_mean_speeds(scene):
    roadmap, agents, goals = scene
    inputs = profile_inputs(agents, goals, roadmap, FeatureConfig())
    np.testing.assert_allclose(inputs.x[:, 3:N_EGO], np.repeat(agents.speed[goals.agent][:, None], 3, 1), rtol=1e-6)
    scaled = np.stack([agents.speed * f for f in (0.9, 1.0, 1.1)], axis=1)
    with_hist = AgentState(**{**agents.__dict__, 'mean_speed': scaled})
    x = profile_inputs(with_hist, goals, roadmap, FeatureConfig()).x
    np.testing.assert_allclose(x[:, 3], 0.9 * agents.speed[goals.agent], rtol=1e-6)
    np.testing.assert_allclose(x[:, 5], 1.1 * agents.speed[goals.agent], rtol=1e-6)


def test_an_overlapping_vehicle_ahead_is_not_a_front_agent(scene):
    roadmap, agents, goals = scene
    cfg = FeatureConfig()
    base = profile_inputs(agents, goals, roadmap, cfg)
    r = int(np.flatnonzero(~base.change & (base.n_front >= 1) & (base.n_front < 3))[0])
    a = int(goals.agent[r])
    # a ghost of the agent itself 1 m ahead (boxes overlapping by length - 1 m), same lane, same motion
    ghost = {k: np.append(v, v[a]) for k, v in agents.__dict__.items() if v is not None}
    ghost['id'][-1] = agents.id.max() + 1
    ghost['x'][-1] += np.cos(agents.yaw[a])
    ghost['y'][-1] += np.sin(agents.yaw[a])
    with_ghost = AgentState(**ghost)
    got = profile_inputs(with_ghost, goals, roadmap, cfg)
    assert got.n_front[r] == base.n_front[r] and got.expert[r] == base.expert[r]
    np.testing.assert_array_equal(got.x[r], base.x[r])
    # with the rule off the ghost is the nearest leader, at a negative gap
    off = profile_inputs(with_ghost, goals, roadmap, FeatureConfig(min_front_gap=-100.0))
    assert off.n_front[r] == base.n_front[r] + 1
    assert off.x[r, FRONT_START + 3] == pytest.approx(1.0 - agents.length[a], abs=1e-4)
