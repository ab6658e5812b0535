"""Goal extraction on both maps: the manoeuvres of issue 3, stable ids, and well-formed target paths."""

from __future__ import annotations

import numpy as np
import pytest

from flash_ros.config import GoalConfig
from flash_ros.data.ngsim import read_ngsim
from flash_ros.frame import AgentState, GoalType
from flash_ros.map.goals import extract_goals
from flash_ros.map.roadmap import RoadMap

SAMPLES = {'us101': 'sample-us101-0750am-0752am.txt.gz', 'i80': 'sample-i80-0400-0401.txt.gz'}


@pytest.fixture(scope='module')
def maps():
    return {site: RoadMap.for_site(site) for site in SAMPLES}


@pytest.fixture(scope='module')
def rows(shared_ngsim):
    return {site: read_ngsim(shared_ngsim / 'replica' / f, site=site).rows for site, f in SAMPLES.items()}


def agents_of(rm: RoadMap, r: np.ndarray) -> AgentState:
    n = len(r)
    return AgentState(id=r['vehicle'].astype(np.uint32), x=r['x'].astype(float), y=r['y'].astype(float),
                      yaw=r['yaw'].astype(float), speed=r['speed'].astype(float), accel=r['accel'].astype(float),
                      length=r['length'].astype(float), width=r['width'].astype(float),
                      cls=r['cls'].astype(np.uint8), lane=rm.lane_at(r['x'], r['y'], r['yaw']) if n else
                      np.zeros(0, np.int64))


def goal_types_per_row(rm, r, cfg=None):
    g = extract_goals(rm, agents_of(rm, r), cfg or GoalConfig())
    return [set(g.goal_type[g.agent == i].tolist()) for i in range(len(r))], g


def test_map_goals_us101_on_ramp_has_enter(maps, rows):
    r = rows['us101']
    rm = maps['us101']
    ramp = r[(r['lane'] == 7)][::50]
    ramp = ramp[rm.numbers[rm.lane_at(ramp['x'], ramp['y'], ramp['yaw'])] == 7]
    assert len(ramp) > 20
    types, _ = goal_types_per_row(rm, ramp)
    assert all(GoalType.ENTER in t for t in types)


def test_map_goals_i80_acceleration_lane_has_enter(maps, rows):
    r = rows['i80']
    rm = maps['i80']
    acc = r[r['lane'] == 7]
    # rows whose centre is in the lane-7 region (the replica's Lane_ID follows the front centre)
    acc = acc[rm.numbers[rm.lane_at(acc['x'], acc['y'], acc['yaw'])] == 7]
    assert len(acc) > 20
    types, g = goal_types_per_row(rm, acc[::10])
    assert all(GoalType.ENTER in t for t in types)
    # the target of ENTER is a main lane (Lane_ID 6)
    enter = g.goal_type == GoalType.ENTER
    assert set(maps['i80'].numbers[g.lane[enter]].tolist()) == {6}


def test_map_goals_aux_lane_upstream_of_off_ramp_has_exit(maps, rows):
    r = rows['us101']
    rm = maps['us101']
    aux = r[r['lane'] == 6][::25]
    aux = aux[rm.numbers[rm.lane_at(aux['x'], aux['y'], aux['yaw'])] == 6]
    assert len(aux) > 20
    types, g = goal_types_per_row(rm, aux)
    assert all(GoalType.EXIT in t for t in types)
    # EXIT paths run along lane 6 into the off-ramp (Lane_ID 8), and those starting late end on it
    ex = g.path[g.goal_type == GoalType.EXIT]
    on = rm.numbers[rm.lane_at(ex[..., 0].ravel(), ex[..., 1].ravel())].reshape(ex.shape[:2])
    assert set(np.unique(on).tolist()) == {6, 8}
    late = ex[:, 0, 0] > 0.3048 * 1330.0 - 100.0
    assert late.any() and np.all(on[late, -1] == 8)


def test_map_goals_exit_disappears_after_off_ramp(maps, rows):
    rm = maps['us101']
    r = rows['us101']
    lane5 = r[r['lane'] == 5]
    diverge_x = 0.3048 * 1330.0
    before = lane5[(lane5['x'] > diverge_x - 150) & (lane5['x'] < diverge_x - 10)][::20]
    after = lane5[lane5['x'] > diverge_x + 10][::20]
    assert len(before) > 10 and len(after) > 10
    tb, _ = goal_types_per_row(rm, before)
    ta, _ = goal_types_per_row(rm, after)
    assert all(GoalType.EXIT in t for t in tb)
    assert not any(GoalType.EXIT in t for t in ta)


@pytest.mark.parametrize('site', ['us101', 'i80'])
def test_map_goals_left_most_lane_has_no_change_left(maps, rows, site):
    r = rows[site]
    left = r[r['lane'] == 1][::40]
    inner = r[r['lane'] == 3][::40]
    tl, _ = goal_types_per_row(maps[site], left)
    ti, _ = goal_types_per_row(maps[site], inner)
    assert not any(GoalType.CHANGE_LEFT in t for t in tl)
    assert all({GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT} <= t for t in ti)


@pytest.mark.parametrize('site', ['us101', 'i80'])
def test_map_goal_ids_stable_for_lane_keeper(maps, rows, site):
    """Every frame of a vehicle that never changes Lane_ID (crossing lane sections) has the same goal ids."""
    rm = maps[site]
    r = rows[site]
    veh, first = np.unique(r['vehicle'], return_index=True)
    lanes_per_veh = np.array([len(np.unique(r['lane'][r['vehicle'] == v])) for v in veh[:200]])
    checked = 0
    for v in veh[:200][lanes_per_veh == 1]:
        track = r[r['vehicle'] == v]
        if track['lane'][0] not in (2, 3, 4) or np.ptp(track['x']) < 150.0:
            continue
        # every goal, FOLLOW_OFFSET included (by default it comes and goes with |offset| vs offset_min)
        g = extract_goals(rm, agents_of(rm, track), GoalConfig(offset_min=0.0))
        ids = [tuple(sorted(g.goal_id[g.agent == i].tolist())) for i in range(len(track))]
        assert len(set(ids)) == 1, f'{site} vehicle {v}: goal ids change: {sorted(set(ids))}'
        checked += 1
    assert checked >= 5


def test_map_goal_paths_well_formed(maps, rows):
    cfg = GoalConfig()
    for site, rm in maps.items():
        r = rows[site]
        frame = r[r['frame'] == np.bincount(r['frame']).argmax()]
        ag = agents_of(rm, frame)
        g = extract_goals(rm, ag, cfg)
        p = int(round(cfg.path_length / cfg.path_spacing)) + 1
        assert g.path.shape == (len(g), p, 2) and g.path.dtype == np.float64
        step = np.hypot(*np.diff(g.path, axis=1).transpose(2, 0, 1))
        assert np.all(np.abs(step - cfg.path_spacing) < 0.05 * cfg.path_spacing + 0.02)
        # ids unique per agent; every agent on the map has FOLLOW_LANE or EXIT, and FOLLOW_OFFSET exactly
        # when it is at least offset_min off its lane centre
        key = g.agent.astype(np.int64) * 10000 + g.goal_id
        assert len(np.unique(key)) == len(key)
        _, d = rm.frenet(np.maximum(ag.lane, 0), ag.x, ag.y)
        for i in np.flatnonzero(ag.lane >= 0):
            t = set(g.goal_type[g.agent == i].tolist())
            assert GoalType.FOLLOW_LANE in t or GoalType.EXIT in t
            assert (GoalType.FOLLOW_OFFSET in t) == (abs(d[i]) >= cfg.offset_min)
        # paths start at the projection on their target lane: follow paths at the agent (within its offset)
        fl = g.goal_type == GoalType.FOLLOW_OFFSET
        start = g.path[fl, 0]
        assert np.all(np.hypot(start[:, 0] - ag.x[g.agent[fl]], start[:, 1] - ag.y[g.agent[fl]]) < 0.1)
        # change paths into main lanes start on the target lane's centre line
        main = np.array([ln.mainline for ln in rm.lanes])
        ch = np.isin(g.goal_type, [GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT]) & main[g.lane]
        _, d = rm.frenet(g.lane[ch], g.path[ch, 0, 0], g.path[ch, 0, 1])
        assert np.all(np.abs(d) < 1e-6)


def test_map_lane_end_merges_into_neighbour(maps):
    """I-80 lane 7 ends at 700 ft: its follow path must end on lane 6, not run off the road."""
    rm = maps['i80']
    acc = rm.lane_by_number(7)[-1]
    p, h = rm.point_at(np.array([acc]), np.array([100.0]))
    ag = AgentState(id=np.array([1], np.uint32), x=p[:, 0], y=p[:, 1], yaw=h, speed=np.array([15.0]),
                    accel=np.zeros(1), length=np.array([4.5]), width=np.array([1.8]), cls=np.array([2], np.uint8),
                    lane=np.array([acc]))
    g = extract_goals(rm, ag, GoalConfig())
    follow = g.path[g.goal_type == GoalType.FOLLOW_LANE][0]
    on = rm.lane_at(follow[:, 0], follow[:, 1])
    assert np.all(on >= 0)
    assert rm.numbers[on[-1]] == 6


def test_map_goals_agents_off_map_get_none(maps):
    rm = maps['us101']
    ag = AgentState(id=np.array([1, 2], np.uint32), x=np.array([100.0, 100.0]), y=np.array([-200.0, -5.0]),
                    yaw=np.zeros(2), speed=np.full(2, 10.0), accel=np.zeros(2), length=np.full(2, 4.5),
                    width=np.full(2, 1.8), cls=np.full(2, 2, np.uint8), lane=np.zeros(2, np.int64))
    ag.lane = rm.lane_at(ag.x, ag.y, ag.yaw)
    g = extract_goals(rm, ag, GoalConfig())
    assert ag.lane[0] == -1 and not np.any(g.agent == 0) and np.any(g.agent == 1)
    ag.x[1] = np.nan  # a lane from an earlier frame but no position now
    assert len(extract_goals(rm, ag, GoalConfig())) == 0


def test_map_goal_ids_survive_a_lane_change(maps, rows):
    """When Lane_ID flips 3 -> 2 mid-change, CHANGE_LEFT into 2 and FOLLOW_LANE of 2 share an id (and 3 likewise)."""
    rm = maps['us101']
    r = rows['us101']
    key = r['vehicle'].astype(np.int64)
    num = rm.numbers[rm.lane_at(r['x'], r['y'], r['yaw'])]
    flip = np.flatnonzero((key[1:] == key[:-1]) & (num[:-1] == 3) & (num[1:] == 2))
    pairs = np.stack([flip, flip + 1], axis=1).ravel()
    ag = agents_of(rm, r[pairs])
    ok = (rm.numbers[ag.lane][0::2] == 3) & (rm.numbers[ag.lane][1::2] == 2)
    assert ok.sum() >= 5
    g = extract_goals(rm, ag, GoalConfig())
    for k in np.flatnonzero(ok):
        before, after = 2 * k, 2 * k + 1
        ids_b = {int(t): int(i) for t, i in zip(g.goal_type[g.agent == before], g.goal_id[g.agent == before],
                                                 strict=True)}
        ids_a = {int(t): int(i) for t, i in zip(g.goal_type[g.agent == after], g.goal_id[g.agent == after],
                                                 strict=True)}
        assert ids_b[GoalType.CHANGE_LEFT] == ids_a[GoalType.FOLLOW_LANE]
        assert ids_b[GoalType.FOLLOW_LANE] == ids_a[GoalType.CHANGE_RIGHT]
        assert ids_b[GoalType.FOLLOW_OFFSET] != ids_a[GoalType.FOLLOW_OFFSET]  # offset goals follow the own lane


def _agent_at(rm: RoadMap, lane: int, s: float, d: float = 0.0) -> AgentState:
    p, h = rm.point_at(np.array([lane]), np.array([s]))
    p = p + d * np.stack([-np.sin(h), np.cos(h)], axis=1)
    return AgentState(id=np.array([1], np.uint32), x=p[:, 0], y=p[:, 1], yaw=h, speed=np.array([15.0]),
                      accel=np.zeros(1), length=np.array([4.5]), width=np.array([1.8]), cls=np.array([2], np.uint8),
                      lane=rm.lane_at(p[:, 0], p[:, 1], h))


def test_map_goals_depth_and_offset_min(maps):
    """depth limits the downstream search (lane 5 before the weave sees the exit only from depth 2);
    offset_min suppresses FOLLOW_OFFSET for agents near their lane centre."""
    rm = maps['us101']
    lane5_up = rm.lane_by_number(5)[0]
    ag = _agent_at(rm, lane5_up, 100.0, d=0.3)
    types = {k: set(extract_goals(rm, ag, GoalConfig(depth=k)).goal_type.tolist()) for k in (1, 2)}
    assert GoalType.EXIT not in types[1] and GoalType.EXIT in types[2]
    g = extract_goals(rm, ag, GoalConfig(offset_min=0.5))
    assert GoalType.FOLLOW_OFFSET not in set(g.goal_type.tolist())
    g = extract_goals(rm, ag, GoalConfig(offset_min=0.2))
    off = g.goal_type == GoalType.FOLLOW_OFFSET
    assert off.sum() == 1 and g.offset[off][0] == pytest.approx(0.3, abs=1e-6)
    _, d = rm.frenet(np.full(g.path.shape[1], lane5_up), g.path[off][0, :, 0], g.path[off][0, :, 1])
    assert np.allclose(d[:50], 0.3, atol=0.03)  # the offset path runs 0.3 m left of the centre line


def test_map_goals_downstream_enter_path_blends_into_lane_5(maps):
    """US-101 on-ramp: the ENTER path follows the ramp, then blends into lane 5 after the merge."""
    rm = maps['us101']
    ramp = rm.lane_by_number(7)[0]
    ag = _agent_at(rm, ramp, rm.lanes[ramp].length - 40.0)
    g = extract_goals(rm, ag, GoalConfig())
    path = g.path[g.goal_type == GoalType.ENTER][0]
    on = rm.numbers[rm.lane_at(path[:, 0], path[:, 1])]
    assert on[0] == 7 and on[-1] == 5 and 6 in set(on.tolist())
    step = np.hypot(*np.diff(path, axis=0).T)
    assert np.all(np.abs(step - 1.0) < 0.05)


def test_map_goals_resample_uniform_removes_kink_steps():
    """A 1-m offset of a polyline with a 0.1-rad kink has one long step on the outside; resampled, every
    step is the spacing and the points stay on the shifted polyline."""
    from flash_ros.map.goals import resample_uniform

    h = 1.0
    s = np.arange(40.0)
    turn = 0.1
    base = np.where(s[:, None] < 20, np.stack([s, 0 * s], 1),
                    np.stack([20 + (s - 20) * np.cos(turn), (s - 20) * np.sin(turn)], 1))
    seg = np.diff(base, axis=0)
    nrm = np.stack([seg[:, 1], -seg[:, 0]], 1) / np.hypot(*seg.T)[:, None]  # right normals
    shifted = base + np.r_[nrm, nrm[-1:]] * 1.0
    raw = np.hypot(*np.diff(shifted, axis=0).T)
    assert raw.max() > 1.09  # the defect the resampling removes
    out = resample_uniform(shifted[None], h)[0]
    # arc steps are exactly h; the chord of the one step across the corner is 0.4 mm shorter
    assert np.allclose(np.hypot(*np.diff(out, axis=0).T), h, atol=1e-3)
    assert np.allclose(out[0], shifted[0])
    # every point lies on the shifted polyline
    a, b = shifted[:-1], shifted[1:]
    ab = b - a
    t = np.clip(np.einsum('mij,ij->mi', out[:, None] - a[None], ab) / np.einsum('ij,ij->i', ab, ab), 0, 1)
    dist = np.hypot(*(a[None] + t[..., None] * ab[None] - out[:, None]).transpose(2, 0, 1)).min(axis=1)
    assert dist.max() < 1e-9


def test_map_goals_centred_vehicle_has_no_follow_offset(maps):
    """Issue 15: FOLLOW_OFFSET of a vehicle within offset_min (0.2 m) of its lane centre would duplicate
    FOLLOW_LANE and split the posterior; it is made only from offset_min on."""
    rm = maps['us101']
    lane = rm.lane_by_number(3)[0]
    assert GoalConfig().offset_min == pytest.approx(0.2)
    for d, has in ((0.0, False), (0.15, False), (-0.19, False), (0.25, True), (-0.6, True)):
        g = extract_goals(rm, _agent_at(rm, lane, 100.0, d=d), GoalConfig())
        off = g.goal_type == GoalType.FOLLOW_OFFSET
        assert off.any() == has, d
        assert np.sum(g.goal_type == GoalType.FOLLOW_LANE) == 1
        if has:
            assert g.offset[off][0] == pytest.approx(d, abs=1e-6)
