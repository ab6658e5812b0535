"""The speed-pass rewrites against the straightforward formulations they replaced (exact equality).

- neighbour selection (row-wise argmins per distinct (agent, line) row) against a lexsort of all
  candidates, on a real frame and on a frame with exact ties (duplicated agents);
- box distances (stacked, (corner, box) layout) against the pair-at-a-time helpers;
- goals in goal-id order against the template order;
- the output table against a plain gather-and-interpolate of the trajectories.
"""

import numpy as np
import pytest

from flash_ros.config import FeatureConfig, GoalConfig, PredictorConfig
from flash_ros.data.ngsim import frame_groups, frames, read_ngsim
from flash_ros.frame import AgentState, Frame
from flash_ros.learning.samples import track_state
from flash_ros.map.goals import extract_goals
from flash_ros.map.roadmap import RoadMap
from flash_ros.predictor import Predictor
from flash_ros.profiles.features import _point_box_dist, box_corners, box_distance, lane_lines, neighbours

SAMPLE = 'replica/sample-us101-0750am-0752am.txt.gz'


@pytest.fixture(scope='module')
def rows(shared_ngsim):
    return read_ngsim(shared_ngsim / SAMPLE, site='us101').rows


@pytest.fixture(scope='module')
def scene(rows):
    roadmap = RoadMap.for_site('us101')
    state = track_state(rows)
    speed, accel, yaw = state.speed, state.accel, state.yaw
    order, starts = frame_groups(rows)
    ends = np.r_[starts[1:], order.size]
    g = int(np.argmax(ends - starts))
    mem = order[starts[g]:ends[g]]
    agents = AgentState(id=rows['vehicle'][mem].astype(np.uint32), x=rows['x'][mem], y=rows['y'][mem],
                        yaw=yaw[mem], speed=speed[mem], accel=accel[mem], length=rows['length'][mem].astype(float),
                        width=rows['width'][mem].astype(float), cls=rows['cls'][mem],
                        lane=roadmap.lane_at(rows['x'][mem], rows['y'][mem], yaw[mem]))
    return roadmap, agents


def on_line(reach: np.ndarray, line_lane: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """(m, n) bool: agent lane[j] is on the lane line of line_lane[i]; -1 on either side is never."""
    line_lane = np.asarray(line_lane, dtype=np.int64)
    lane = np.asarray(lane, dtype=np.int64)
    n_l = reach.shape[0]
    ok_i = (line_lane >= 0) & (line_lane < n_l)
    ok_j = (lane >= 0) & (lane < n_l)
    out = reach[np.where(ok_i, line_lane, 0)[:, None], np.where(ok_j, lane, 0)[None, :]]
    return out & ok_i[:, None] & ok_j[None, :]


def _reference_select(agent, line_lane, active, ok, key, lane, reach, k):
    """The selection as first written: all candidates of every distinct row, lexsorted by (row, key)."""
    m = agent.size
    idx, valid = np.zeros((m, k), np.int64), np.zeros((m, k), bool)
    if k == 0 or m == 0 or not active.any():
        return idx, valid
    n_l = reach.shape[0]
    pair = np.where(active & (line_lane >= 0) & (line_lane < n_l), agent * (n_l + 1) + line_lane, -1)
    uniq, inv = np.unique(pair, return_inverse=True)
    ua, ul = uniq // (n_l + 1), uniq % (n_l + 1)
    cand = ok[ua] & on_line(reach, np.where(uniq >= 0, ul, -1), lane)
    r, c = np.nonzero(cand)
    order = np.lexsort((key[ua[r], c], r))
    r, c = r[order], c[order]
    rank = np.arange(r.size) - np.searchsorted(r, r)
    keep = rank < k
    u_idx, u_val = np.zeros((uniq.size, k), np.int64), np.zeros((uniq.size, k), bool)
    u_idx[r[keep], rank[keep]] = c[keep]
    u_val[r[keep], rank[keep]] = True
    return u_idx[inv], u_val[inv]


def _reference_neighbours(agents, goals, roadmap, cfg):
    reach = lane_lines(roadmap)
    lane = np.asarray(agents.lane, np.int64)
    nb = neighbours(agents, goals, roadmap, cfg)  # for the goal family only
    agent = np.asarray(goals.agent, np.int64)
    dx = agents.x[None, :] - agents.x[:, None]
    dy = agents.y[None, :] - agents.y[:, None]
    dist = np.hypot(dx, dy)
    lon = dx * np.cos(agents.yaw)[:, None] + dy * np.sin(agents.yaw)[:, None]
    near = dist <= cfg.radius
    np.fill_diagonal(near, False)
    followed = np.where(nb.change, lane[agent], goals.lane)
    front = _reference_select(agent, followed, np.ones(agent.size, bool), near & (lon > 0), lon, lane, reach,
                              cfg.max_front)
    side = _reference_select(agent, goals.lane, nb.change, near, dist, lane, reach, cfg.max_side)
    return nb, front, side, lon, dist


def _check_neighbours(agents, roadmap):
    cfg = FeatureConfig()
    goals = extract_goals(roadmap, agents, GoalConfig())
    nb, (f_idx, f_val), (s_idx, s_val), lon, dist = _reference_neighbours(agents, goals, roadmap, cfg)
    rows = goals.agent[:, None]
    assert np.array_equal(nb.front, f_idx) and np.array_equal(nb.front_valid, f_val)
    assert np.array_equal(nb.side, s_idx) and np.array_equal(nb.side_valid, s_val)
    assert np.array_equal(nb.front_lon, lon[rows, f_idx]) and np.array_equal(nb.side_lon, lon[rows, s_idx])
    assert np.array_equal(nb.side_dist, dist[rows, s_idx])
    return nb


def test_neighbour_selection_matches_the_lexsort_reference(scene):
    roadmap, agents = scene
    nb = _check_neighbours(agents, roadmap)
    assert nb.front_valid.sum() > 100 and nb.side_valid.sum() > 50


def test_neighbour_selection_breaks_exact_ties_by_agent_index(scene):
    roadmap, agents = scene
    # every agent twice (same position, heading, lane): each distance and offset appears twice
    idx = np.repeat(np.arange(len(agents)), 2)
    twins = agents.take(idx)
    twins.id = np.arange(len(idx), dtype=np.uint32)
    nb = _check_neighbours(twins, roadmap)
    assert nb.front_valid.sum() > 100


def test_neighbours_at_the_radius_match_the_hypot_rule(scene):
    roadmap, agents = scene
    # copies of the first agents shifted by the radius (and a hair less / more) along x and along a diagonal:
    # pairs whose squared distance falls in the band where hypot itself decides
    base = agents.take(np.arange(20))
    r = FeatureConfig().radius
    parts = [agents]
    for shift in (r, r * (1 - 1e-15), r * (1 + 1e-15), np.nextafter(r, 0.0)):
        for ux, uy in ((1.0, 0.0), (0.6, 0.8)):
            c = base.take(np.arange(20))
            c.x, c.y = base.x + shift * ux, base.y + shift * uy
            parts.append(c)
    fields = ('x', 'y', 'yaw', 'speed', 'accel', 'length', 'width', 'cls', 'lane')
    merged = AgentState(id=np.arange(sum(len(p) for p in parts), dtype=np.uint32),
                        **{f: np.concatenate([getattr(p, f) for p in parts]) for f in fields})
    _check_neighbours(merged, roadmap)


def test_box_distance_matches_the_pair_at_a_time_helpers():
    rng = np.random.default_rng(3)
    k = 400
    xa, ya, xb = rng.uniform(0, 50, k), rng.uniform(-5, 5, k), rng.uniform(0, 50, k)
    yb = ya + rng.choice([-3.6, 0.0, 3.6], k) + rng.normal(0, 0.5, k)
    ha, hb = rng.normal(0, 0.3, k), rng.normal(0, 0.3, k)
    la, lb, wa, wb = rng.uniform(3, 15, k), rng.uniform(3, 15, k), rng.uniform(1.5, 2.6, k), rng.uniform(1.5, 2.6, k)
    got = box_distance(xa, ya, ha, la, wa, xb, yb, hb, lb, wb)
    # reference: corners of one box against the other box both ways, separating axes one at a time
    ca, cb = box_corners(xa, ya, ha, la, wa), box_corners(xb, yb, hb, lb, wb)
    d_ab = _point_box_dist(cb[..., 0], cb[..., 1], xa[:, None], ya[:, None], ha[:, None], 0.5 * la[:, None],
                           0.5 * wa[:, None]).min(axis=1)
    d_ba = _point_box_dist(ca[..., 0], ca[..., 1], xb[:, None], yb[:, None], hb[:, None], 0.5 * lb[:, None],
                           0.5 * wb[:, None]).min(axis=1)
    sep = np.zeros(k, bool)
    for h in (ha, ha + np.pi / 2, hb, hb + np.pi / 2):
        ra = 0.5 * (la * np.abs(np.cos(h - ha)) + wa * np.abs(np.sin(h - ha)))
        rb = 0.5 * (lb * np.abs(np.cos(h - hb)) + wb * np.abs(np.sin(h - hb)))
        sep |= np.abs((xb - xa) * np.cos(h) + (yb - ya) * np.sin(h)) > ra + rb
    want = np.where(sep, np.minimum(d_ab, d_ba), 0.0)
    assert np.array_equal(got, want)
    assert (got == 0).any() and (got > 0).any()


def test_goals_by_id_are_the_template_rows_reordered(scene):
    roadmap, agents = scene
    cfg = GoalConfig()
    a, b = extract_goals(roadmap, agents, cfg), extract_goals(roadmap, agents, cfg, by_id=True)
    key_a = a.agent.astype(np.int64) * 2**32 + a.goal_id
    key_b = b.agent.astype(np.int64) * 2**32 + b.goal_id
    assert np.all(np.diff(key_b) > 0)
    order = np.argsort(key_a, kind='stable')
    for name in ('agent', 'goal_id', 'goal_type', 'lane', 'path', 'offset'):
        assert np.array_equal(getattr(a, name)[order], getattr(b, name)), name


@pytest.mark.parametrize('output_dt', [0.1, 0.2, 0.3])
def test_output_table_is_the_interpolated_trajectories(rows, output_dt):
    pred = Predictor(PredictorConfig(site='us101', output_dt=output_dt))
    for fr in list(frames(rows))[:12]:
        out = pred.step(Frame(fr.stamp, fr.objects))
    keys, traj = pred.last_trajectories
    t_out = pred._t_out
    f = t_out / pred.cfg.trajectory.dt
    i0 = np.minimum(np.floor(f + 1e-9).astype(np.int64), traj.x.shape[1] - 2)
    w = f - i0
    grid = out.table.reshape(len(keys), t_out.size)
    assert np.array_equal(grid['id'], np.repeat((keys >> np.uint64(32)).astype(np.uint32)[:, None], t_out.size, 1))
    assert np.array_equal(grid['goal'][:, 0], (keys & np.uint64(0xFFFFFFFF)).astype(np.uint32))
    for name in ('x', 'y', 'yaw', 'speed', 'cov_xx', 'cov_xy', 'cov_yy'):
        arr = getattr(traj, name)
        want = ((1.0 - w) * arr[:, i0] + w * arr[:, i0 + 1]).astype(out.table.dtype[name])
        if want.dtype == np.float32:  # bit-exact after the rounding to the wire type
            assert np.array_equal(grid[name].view(np.uint32), want.view(np.uint32)), name
        else:  # x, y are float64 on the wire: the same interpolation up to the order of the float64 operations
            np.testing.assert_allclose(grid[name], want, rtol=1e-12, atol=0, err_msg=name)
