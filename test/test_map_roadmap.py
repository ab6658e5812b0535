"""RoadMap: the bundled maps load, their lane graph is the NGSIM layout, and lane_at matches Lane_ID."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flash_ros.data.ngsim import read_ngsim
from flash_ros.map.build import FT, local_to_map
from flash_ros.map.roadmap import MapError, RoadMap

SAMPLES = {'us101': 'sample-us101-0750am-0752am.txt.gz', 'i80': 'sample-i80-0400-0401.txt.gz'}


@pytest.fixture(scope='module', params=['us101', 'i80'])
def site_map(request):
    return request.param, RoadMap.for_site(request.param)


def _lane(rm: RoadMap, number: int, local_y_ft: float) -> int:
    """Index of the lane with NGSIM number `number` whose stretch contains Local_Y."""
    for i in rm.lane_by_number(number):
        s, _ = rm.frenet(i, FT * local_y_ft, rm.lanes[i].centre[0, 1])
        if 0.0 <= float(s) <= rm.lanes[i].length:
            return i
    raise AssertionError(f'no lane {number} at Local_Y {local_y_ft}')


def test_map_lane_numbers_per_site(site_map):
    site, rm = site_map
    want = {'us101': {1, 2, 3, 4, 5, 6, 7, 8}, 'i80': {1, 2, 3, 4, 5, 6, 7}}[site]
    assert {ln.number for ln in rm.lanes} == want


def test_map_lane_types_and_graph_us101():
    rm = RoadMap.for_site('us101')
    ramp = _lane(rm, 7, 200.0)
    aux_up = _lane(rm, 6, 600.0)
    aux_down = _lane(rm, 6, 1300.0)
    off = _lane(rm, 8, 1500.0)
    assert rm.lanes[ramp].type == 'onRamp' and rm.lanes[off].type == 'offRamp'
    assert rm.lanes[aux_up].type == 'entry' and rm.lanes[aux_down].type == 'exit'
    assert rm.lanes[ramp].successors == [aux_up]
    assert rm.lanes[aux_down].successors == [off]
    assert rm.lanes[aux_up].left == _lane(rm, 5, 600.0) and rm.lanes[aux_up].right == -1
    # lane 5 upstream of the weave continues in lane 5, and the off-ramp has no neighbour
    l5 = _lane(rm, 5, 100.0)
    assert [rm.lanes[i].number for i in rm.lanes[l5].successors] == [5]
    assert rm.lanes[off].left == -1 and rm.lanes[off].right == -1
    assert rm.lanes[_lane(rm, 1, 1000.0)].left == -1


def test_map_lane_types_and_graph_i80():
    rm = RoadMap.for_site('i80')
    acc = _lane(rm, 7, 300.0)
    assert rm.lanes[acc].centre[-1, 0] == pytest.approx(0.3048 * 700.0, abs=0.2)
    assert rm.lanes[acc].type == 'entry'
    # past 700 ft lane 7 continues only as the merge taper (CAD road edge), which NGSIM counts as lane 6
    (taper,) = rm.lanes[acc].successors
    assert rm.lanes[taper].type == 'entry' and rm.lanes[taper].number == 6 and rm.lanes[taper].successors == []
    assert rm.lanes[taper].width[0] == pytest.approx(3.6576, abs=0.01) and rm.lanes[taper].width[-1] < 0.05
    assert rm.lanes[taper].centre[-1, 0] == pytest.approx(0.3048 * 1140.0, abs=0.5)
    assert rm.lanes[acc].left == _lane(rm, 6, 300.0)
    assert rm.lanes[_lane(rm, 7, -100.0)].type == 'onRamp'
    assert rm.lanes[_lane(rm, 1, 300.0)].type == 'HOV'
    assert rm.lanes[_lane(rm, 6, 1300.0)].right == -1


def test_map_extends_past_study_area(site_map):
    site, rm = site_map
    end_ft = {'us101': 2100.0, 'i80': 1650.0}[site]
    for number in range(1, 6):
        last = rm.lane_by_number(number)[-1]
        assert rm.lanes[last].centre[-1, 0] >= FT * end_ft + 200.0
        assert rm.lanes[rm.lane_by_number(number)[0]].centre[0, 0] <= -50.0


def test_map_frenet_roundtrip(site_map):
    _, rm = site_map
    rng = np.random.default_rng(3)
    lane = rng.integers(0, len(rm.lanes), 500)
    s = rng.uniform(0.0, rm.lengths[lane])
    d = rng.uniform(-1.5, 1.5, 500)
    p, h = rm.point_at(lane, s)
    q = p + d[:, None] * np.stack([-np.sin(h), np.cos(h)], axis=1)
    s2, d2 = rm.frenet(lane, q[:, 0], q[:, 1])
    np.testing.assert_allclose(s2, s, atol=1e-6)
    np.testing.assert_allclose(d2, d, atol=1e-6)
    # and the lane at that point (well inside) is that lane or a lane of the same NGSIM number
    inside = np.abs(d) < 0.3 * rm.width_at(lane, s)
    got = rm.lane_at(q[inside, 0], q[inside, 1], h[inside])
    assert np.all(rm.numbers[got] == rm.numbers[lane[inside]])


def test_map_centreline_offset_and_spacing():
    rm = RoadMap.for_site('us101')
    lane = _lane(rm, 3, 1000.0)
    xy, s = rm.centreline(lane, offset=1.0, spacing=2.0)
    assert np.allclose(np.diff(s)[:-1], 2.0) and s[-1] == pytest.approx(rm.lanes[lane].length)
    _, d = rm.frenet(lane, xy[:, 0], xy[:, 1])
    np.testing.assert_allclose(d, 1.0, atol=1e-9)


def test_map_lane_at_off_map_and_heading():
    rm = RoadMap.for_site('us101')
    p = local_to_map(np.array([30.0, 30.0, 400.0]), np.array([1000.0, 1000.0, 1000.0]))
    got = rm.lane_at(p[:, 0], p[:, 1], np.array([0.0, np.pi, 0.0]), strict_heading=True)
    assert got[0] >= 0 and rm.lanes[got[0]].number == 3
    assert got[1] == -1  # driving against the lane direction
    assert got[2] == -1  # 120 m right of the road
    loose = rm.lane_at(p[:, 0], p[:, 1], np.array([0.0, np.pi, 0.0]))
    assert loose[1] == got[0] and loose[2] == -1  # default: position decides when no heading fits
    assert rm.lane_at(p[:1, 0], p[:1, 1])[0] == got[0]  # no heading given


def test_map_missing_file_says_where(tmp_path):
    with pytest.raises(MapError, match='not found'):
        RoadMap.load(tmp_path / 'nope.xodr')


@pytest.mark.parametrize('site', ['us101', 'i80'])
def test_map_lane_at_agrees_with_lane_id_on_replica_sample(site, shared_ngsim):
    """Done-when of issue 3: >= 98 % of the rows of the committed replica samples (simulated data)."""
    rm = RoadMap.for_site(site)
    rows = read_ngsim(shared_ngsim / 'replica' / SAMPLES[site], site=site).rows
    got = rm.lane_at(rows['x'], rows['y'], rows['yaw'])
    number = np.where(got >= 0, rm.numbers[np.maximum(got, 0)], 0)
    agree = number == rows['lane']
    assert agree.mean() >= 0.98, f'{site}: lane_at agrees with Lane_ID on {agree.mean():.4f} of rows'
    for lane_id in np.unique(rows['lane']):
        sel = rows['lane'] == lane_id
        assert agree[sel].mean() >= 0.95, f'{site} Lane_ID {lane_id}: {agree[sel].mean():.4f}'


@pytest.mark.parametrize('site', ['us101', 'i80'])
def test_map_lane_at_matches_brute_force(site):
    """The grid index never hides a lane: random points vs an all-lanes Frenet check."""
    rm = RoadMap.for_site(site)
    rng = np.random.default_rng(7)
    lo, hi = rm.bounds
    x = rng.uniform(lo[0], hi[0], 6000)
    y = rng.uniform(lo[1], hi[1], 6000)
    n = len(rm.lanes)
    s, d = rm.frenet(np.repeat(np.arange(n), len(x)), np.tile(x, n), np.tile(y, n))
    s, d = s.reshape(n, -1), d.reshape(n, -1)
    w = rm.width_at(np.repeat(np.arange(n), len(x)), s.ravel()).reshape(n, -1)
    clearly_in = (s > 0.5) & (s < rm.lengths[:, None] - 0.5) & (np.abs(d) < 0.45 * w)
    near = (s > -3) & (s < rm.lengths[:, None] + 3) & (np.abs(d) < 0.5 * w + 3.0)
    got = rm.lane_at(x, y, np.zeros_like(x))
    one = clearly_in.sum(axis=0) == 1
    assert one.sum() > 300
    np.testing.assert_array_equal(got[one], np.argmax(clearly_in[:, one], axis=0))
    far = ~near.any(axis=0)
    assert far.sum() > 300 and np.all(got[far] == -1)


def test_map_site_paths(repo_root):
    from flash_ros.map.roadmap import site_map_path

    for site in ('us101', 'i80'):
        p = site_map_path(site)
        assert p.is_file() and p.name == f'{site}.xodr'
        assert p.read_bytes() == (repo_root / 'config' / 'maps' / f'{site}.xodr').read_bytes()
    with pytest.raises(MapError, match='unknown site'):
        site_map_path('m25')


def test_map_committed_maps_are_current(tmp_path):
    """The committed maps are exactly what build_maps writes (deterministic writer)."""
    from flash_ros.map.build import build_site

    for site in ('us101', 'i80'):
        fresh = build_site(site, tmp_path).read_bytes()
        assert fresh == Path(RoadMap.for_site(site).source).read_bytes(), f'{site}: run `make maps`'


def test_map_lanes_at_contains_best_lane():
    rm = RoadMap.for_site('us101')
    rng = np.random.default_rng(11)
    lane = rng.integers(0, len(rm.lanes), 400)
    s = rng.uniform(0.0, rm.lengths[lane])
    p, h = rm.point_at(lane, s)
    many = rm.lanes_at(p[:, 0], p[:, 1], h)
    best = rm.lane_at(p[:, 0], p[:, 1], h)
    assert many.shape == (400, len(rm.lanes))
    assert np.all(many[np.arange(400), best]) and np.all(many[np.arange(400), lane])
    # on a lane centre away from lane ends only that lane contains the point
    mid = (s > 2.0) & (s < rm.lengths[lane] - 2.0)
    assert np.all(many[mid].sum(axis=1) == 1)
    assert not rm.lanes_at([0.0], [500.0]).any()
    assert not rm.lanes_at(p[:1, 0], p[:1, 1], h[:1] + np.pi).any()
