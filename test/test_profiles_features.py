"""Feature extraction on a real frame of the committed replica sample (simulated US-101 traffic)."""

import numpy as np
import pytest

from flash_ros.config import FeatureConfig, GoalConfig
from flash_ros.data.ngsim import frame_groups, read_ngsim
from flash_ros.frame import AgentState, GoalType
from flash_ros.learning.samples import track_state
from flash_ros.map.goals import extract_goals
from flash_ros.map.roadmap import RoadMap
from flash_ros.motion import history
from flash_ros.profiles.features import (
    box_corners,
    box_distance,
    lane_lines,
    neighbours,
    profile_inputs,
)
from flash_ros.profiles.layout import (
    FRONT_START,
    N_EGO,
    N_FRONT,
    N_SIDE,
    SIDE_FIELDS,
    SIDE_START,
    TREND_START,
    expert_index,
    expert_spec,
)


@pytest.fixture(scope='module')
def scene(shared_ngsim):
    rows = read_ngsim(shared_ngsim / 'replica' / 'sample-us101-0750am-0752am.txt.gz', site='us101').rows
    roadmap = RoadMap.for_site('us101')
    state = track_state(rows)
    speed, accel, yaw = state.speed, state.accel, state.yaw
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
    assert np.all(inputs.x[follow, SIDE_START:TREND_START] == 0)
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


def test_ego_block_carries_the_speed_gains(scene):
    roadmap, agents, goals = scene
    inputs = profile_inputs(agents, goals, roadmap, FeatureConfig())
    np.testing.assert_array_equal(inputs.x[:, 3:N_EGO], 0.0)  # no history: no gain
    scaled = np.stack([agents.speed * f for f in (0.9, 1.0, 1.1)], axis=1)
    with_hist = AgentState(**{**agents.__dict__, 'mean_speed': scaled})
    x = profile_inputs(with_hist, goals, roadmap, FeatureConfig()).x
    v = agents.speed[goals.agent]
    np.testing.assert_allclose(x[:, 3], 0.1 * v, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(x[:, 4], 0.0, atol=1e-5)
    np.testing.assert_allclose(x[:, 5], -0.1 * v, rtol=1e-5, atol=1e-5)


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


def _on_us101(x0, y0, accel, speed):
    """AgentState of vehicles heading +x on the US-101 map with 2 s of 10-Hz history, each holding its acceleration:
    x(t) = x0 + v t + a t^2 / 2 for t = -2.0 ... 0 (v the speed now, the wire's), so the mean speed over the last 2 s
    is v - a and the 2-s speed gain is a."""
    x0, y0, accel, speed = (np.asarray(v, np.float64) for v in (x0, y0, accel, speed))
    n = x0.size
    t = np.round(np.arange(-20, 1) * 0.1, 10)
    ht = np.full((n, history.HISTORY_LEN), np.nan)
    ht[:, -t.size:] = t
    hx = x0[:, None] + speed[:, None] * ht + 0.5 * accel[:, None] * ht ** 2
    hy = np.repeat(y0[:, None], ht.shape[1], axis=1)
    st = history.kinematics(ht, hx, hy, 0.0, speed, np.zeros(n), np.zeros(n))
    roadmap = RoadMap.for_site('us101')
    agents = AgentState(id=np.arange(1, n + 1, dtype=np.uint32), x=x0, y=y0, yaw=st.yaw, speed=st.speed,
                        accel=st.accel, length=np.full(n, 4.5), width=np.full(n, 1.8), cls=np.full(n, 2, np.uint8),
                        lane=roadmap.lane_at(x0, y0, st.yaw), mean_speed=st.mean_speed)
    goals = extract_goals(roadmap, agents, GoalConfig())
    return roadmap, agents, goals


def test_stream_trend_is_the_mean_2s_gain_of_the_other_vehicles_in_view():
    """Four vehicles on three lanes: A sees B (30 m, next lane) and C (40 m behind, other side), not D (62 m ahead);
    B sees A and D, not C (70 m)."""
    y1, y2, y3 = -1.8288, -5.4864, -9.144  # lane centres of NGSIM lanes 1, 2, 3
    accel = np.array([0.3, 0.5, -1.0, 2.0])
    roadmap, agents, goals = _on_us101([0.0, 30.0, -40.0, 62.0], [y2, y3, y1, y2], accel, [20.0, 22.0, 18.0, 25.0])
    assert (agents.lane >= 0).all() and len(set(agents.lane.tolist())) == 3
    np.testing.assert_allclose(agents.speed - agents.mean_speed[:, 2], accel, atol=1e-9)  # the known gains
    x = profile_inputs(agents, goals, roadmap, FeatureConfig()).x
    want = {0: ((0.5 - 1.0) / 2, 1.0), 1: ((0.3 + 2.0) / 2, 1.0), 2: (0.3, 1.0), 3: (0.5, 1.0)}
    for a, (gain, flag) in want.items():
        rows = np.flatnonzero(goals.agent == a)
        assert rows.size, f'agent {a} has no goal'
        np.testing.assert_allclose(x[rows, TREND_START], gain, atol=1e-6, err_msg=f'agent {a}')
        np.testing.assert_array_equal(x[rows, TREND_START + 1], flag, err_msg=f'agent {a}')
        np.testing.assert_allclose(x[rows, N_EGO - 1], accel[a], atol=1e-6)  # its own gain, in the ego block
    # in_view false (the isolated evaluation): every agent as if alone, no front, side or trend
    alone = profile_inputs(agents, goals, roadmap, FeatureConfig(in_view=False))
    np.testing.assert_array_equal(alone.x[:, TREND_START:TREND_START + 2], 0.0)
    assert (alone.n_front == 0).all() and (alone.n_side == 0).all()
    np.testing.assert_array_equal(alone.x[:, :N_EGO], x[:, :N_EGO])


def test_no_one_in_view_gives_flag_and_value_0():
    y2 = -5.4864
    for xs in ([10.0], [0.0, 61.0]):  # alone, or the next vehicle just beyond the radius
        roadmap, agents, goals = _on_us101(xs, [y2] * len(xs), [0.7] * len(xs), [20.0] * len(xs))
        x = profile_inputs(agents, goals, roadmap, FeatureConfig()).x
        assert len(x) >= len(xs)
        np.testing.assert_array_equal(x[:, TREND_START:TREND_START + 2], 0.0)
    # a radius of 70 m puts them in view of each other
    x = profile_inputs(agents, goals, roadmap, FeatureConfig(radius=70.0)).x
    np.testing.assert_allclose(x[:, TREND_START], 0.7, atol=1e-6)
    np.testing.assert_array_equal(x[:, TREND_START + 1], 1.0)
    # without histories every gain is 0 (as in the ego block): someone in view, a steady stream
    blind = AgentState(**{**agents.__dict__, 'mean_speed': None})
    x = profile_inputs(blind, goals, roadmap, FeatureConfig(radius=70.0)).x
    np.testing.assert_array_equal(x[:, TREND_START], 0.0)
    np.testing.assert_array_equal(x[:, TREND_START + 1], 1.0)


def test_stream_trend_on_a_busy_frame_equals_brute_force(shared_ngsim):
    """Every row of a busy replica frame against the mean over a Python loop of all other agents within 60 m; an
    agent with a non-finite gain is left out, never poisons its neighbours."""
    rows = read_ngsim(shared_ngsim / 'replica' / 'sample-us101-0750am-0752am.txt.gz', site='us101').rows
    roadmap = RoadMap.for_site('us101')
    st = track_state(rows)
    order, starts = frame_groups(rows)
    ends = np.r_[starts[1:], order.size]
    g = int(np.argmax(ends - starts))
    m = order[starts[g]:ends[g]]
    mean_speed = st.mean_speed[m].copy()
    mean_speed[5, 2] = np.nan
    agents = AgentState(id=rows['vehicle'][m].astype(np.uint32), x=rows['x'][m], y=rows['y'][m], yaw=st.yaw[m],
                        speed=st.speed[m], accel=st.accel[m], length=rows['length'][m].astype(float),
                        width=rows['width'][m].astype(float), cls=rows['cls'][m],
                        lane=roadmap.lane_at(rows['x'][m], rows['y'][m], st.yaw[m]), mean_speed=mean_speed)
    goals = extract_goals(roadmap, agents, GoalConfig())
    x = profile_inputs(agents, goals, roadmap, FeatureConfig()).x
    gain = agents.speed - mean_speed[:, 2]
    assert len(agents) > 50 and 0.05 < np.abs(gain[np.isfinite(gain)]).mean()
    seen = 0
    for a in np.unique(goals.agent):
        near = [j for j in range(len(agents)) if j != a and np.isfinite(gain[j])
                and np.hypot(agents.x[j] - agents.x[a], agents.y[j] - agents.y[a]) <= 60.0]
        rows_a = goals.agent == a
        want = np.mean(gain[near]) if near else 0.0
        np.testing.assert_allclose(x[rows_a, TREND_START], want, atol=1e-5, err_msg=f'agent {a}')
        np.testing.assert_array_equal(x[rows_a, TREND_START + 1], 1.0 if near else 0.0)
        seen += len(near)
    assert seen > 10 * len(np.unique(goals.agent))
