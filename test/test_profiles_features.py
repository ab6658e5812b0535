"""Feature extraction on a real frame of the committed replica sample (simulated US-101 traffic)."""

import numpy as np
import pytest

from flash_ros.config import FeatureConfig, GoalConfig
from flash_ros.data.ngsim import frame_groups, read_ngsim
from flash_ros.frame import AgentState, GoalType
from flash_ros.learning.samples import track_state
from flash_ros.map.goals import extract_goals
from flash_ros.map.roadmap import RoadMap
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
