"""Lanelet2 maps (flash_ros.map.lanelet2_map) against their OpenDRIVE twins, the lane-change rule, Autoware's
coordinate conventions and projectors, errors, and the bundled NGSIM site maps on real frames.

The twins are built independently (scenariogeneration for .xodr, the lanelet2 API for .osm) from the same
plan views; the same road in both formats must give the same goal types and most likely 5-s points within
0.2 m through the real Predictor (bundled experts).
"""

from __future__ import annotations

import re

import lanelet2_builders as lb
import map_builders as mb
import numpy as np
import pytest
from test_map_opendrive import drive, lane_from, route, through_chain

from flash_ros.config import ConfigError, PredictorConfig, from_flat
from flash_ros.frame import GoalType
from flash_ros.map.goals import lane_templates
from flash_ros.map.lanelet2_map import LaneletBuilder
from flash_ros.map.roadmap import MapError, RoadMap, site_map_path
from flash_ros.predictor import Predictor

WIDTH = mb.WIDTH


@pytest.fixture(scope='module')
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp('maps_llt')


@pytest.fixture(scope='module')
def model():
    from flash_ros.profiles.experts import ProfileModel
    return ProfileModel.load(None)


def match_lanes(a: RoadMap, b: RoadMap) -> list[int]:
    """For each lane of a, the lane of b with the same centre-line ends (both within 0.2 m)."""
    out = []
    for ln in a.lanes:
        d = [np.hypot(*(ln.centre[0] - m.centre[0])) + np.hypot(*(ln.centre[-1] - m.centre[-1])) for m in b.lanes]
        j = int(np.argmin(d))
        assert d[j] < 0.2, (ln, d[j])
        out.append(j)
    assert sorted(out) == list(range(len(b.lanes))), 'the twins have different lanes'
    return out


def goal_types(rm: RoadMap, lane: int) -> list[str]:
    return sorted(g.name for g, _, _ in lane_templates(rm, lane))


def best_points(out) -> dict[int, tuple[np.ndarray, int]]:
    """Most likely 5-s point and its goal type, per agent id."""
    best = out.most_likely()
    res = {}
    for i in np.unique(best['id']):
        rows = best[best['id'] == i]
        last = rows[np.argmax(rows['t'])]
        assert last['t'] == pytest.approx(5.0)
        res[int(i)] = (np.array([last['x'], last['y']], np.float64), int(last['goal_type']))
    return res


def suite_vehicles(name: str, rm: RoadMap) -> list[tuple[list[int], float]]:
    """The vehicles of test_map_opendrive's check of this map (lane chains of the OpenDRIVE twin)."""
    if name == 'curve':
        return [([lane], 120.0 + 40.0 * k) for lane in range(3) for k in range(4)]
    if name in ('two_way', 'lht'):
        return [([lane], s) for lane in range(4) for s in (90.0, 170.0, 250.0)]
    if name == 'merge':
        ramp, ramp_c, right = (lane_from(rm, p) for p in ((56.741, -52.624), (201.63, -13.802), (240.0, -8.75)))
        vehicles = [([ramp, ramp_c, right], 120.0), ([ramp, ramp_c, right], 175.0)]
        return vehicles + [(through_chain(rm, lane_from(rm, (0.0, -WIDTH * (k - 0.5)))), 150.0 + 9.0 * k)
                           for k in (1, 2)]
    right = lane_from(rm, (0.0, -2.5 * WIDTH))
    ramp_c = lane_from(rm, (200.0, -2.5 * WIDTH), end_y=-13.8)
    vehicles = [(through_chain(rm, lane_from(rm, (0.0, -WIDTH * (k - 0.5)))), s) for k in (1, 2, 3)
                for s in (120.0, 170.0)]
    return vehicles + [([right, ramp_c, lane_from(rm, (238.37, -13.80))], 268.0)]


@pytest.mark.parametrize('name', ['curve', 'two_way', 'lht', 'fork', 'merge'])
def test_map_lanelet2_twin_agrees_with_opendrive(folder, model, name):
    """Same lanes, same goal types per lane, and the same vehicles (positions from the OpenDRIVE lanes) get
    the same goal types and most likely 5-s points within 0.2 m on both maps; no CV fallback on either."""
    xodr, osm = getattr(mb, name)(folder), lb.TWINS[name](folder)
    a, b = RoadMap.load(xodr), RoadMap.load(osm)
    pairs = match_lanes(a, b)
    for i, j in enumerate(pairs):
        assert goal_types(a, i) == goal_types(b, j), (name, a.lanes[i], b.lanes[j])
        assert [pairs[k] if k >= 0 else -1 for k in (a.lanes[i].left, a.lanes[i].right)] == \
            [b.lanes[j].left, b.lanes[j].right], (name, i)
        assert sorted(pairs[k] for k in a.lanes[i].successors) == sorted(b.lanes[j].successors), (name, i)
    vehicles = suite_vehicles(name, a)
    routes = [route(a, chain) for chain, _ in vehicles]
    res = [drive(path, model, vehicles, routes=routes) for path in (xodr, osm)]
    assert max(res[0][4]) == 0 and max(res[1][4]) == 0
    pa, pb = best_points(res[0][2]), best_points(res[1][2])
    assert pa.keys() == pb.keys() == set(range(1, len(vehicles) + 1))
    miss = np.array([np.hypot(*(pa[i][0] - pb[i][0])) for i in pa])
    assert miss.max() < 0.2, (name, np.round(miss, 3))
    assert [pa[i][1] for i in pa] == [pb[i][1] for i in pa], name
    for i in pa:  # every agent's goals: the same types in both
        ta = sorted(res[0][2].table['goal_type'][res[0][2].table['id'] == i].tolist())
        tb = sorted(res[1][2].table['goal_type'][res[1][2].table['id'] == i].tolist())
        assert ta == tb, (name, i)


def two_lane_road(folder, dashed_first: bool = True, dashed_second: bool = False):
    """Two lanes, 150 m with a dashed line between them, then 150 m with a solid one (lanelet2 API)."""
    b = LaneletBuilder()
    out = []
    for k, dashed in enumerate((dashed_first, dashed_second)):
        x0, x1 = 150.0 * k, 150.0 * (k + 1)
        edge_l, mid, edge_r = (b.way([(x0, y), (x1, y)], d) for y, d in ((0.0, False), (-WIDTH, dashed),
                                                                          (-2 * WIDTH, False)))
        out.append((b.lanelet(edge_l, mid).id, b.lanelet(mid, edge_r).id))
    return b.write(folder / 'dashed_solid.osm'), out


def test_map_lanelet2_lane_change_only_across_dashed_lines(folder):
    """Neighbours come from the routing graph: across the dashed line the lanes are left / right of each
    other and get CHANGE goals; across the solid line they are not, and get none."""
    path, ids = two_lane_road(folder)
    rm = RoadMap.load(path)
    by_id = {int(ln.road): ln.index for ln in rm.lanes}
    (l1, r1), (l2, r2) = ((by_id[a], by_id[b]) for a, b in ids)
    assert (rm.lanes[l1].right, rm.lanes[r1].left) == (r1, l1)
    assert (rm.lanes[l2].right, rm.lanes[r2].left) == (-1, -1)
    assert rm.lanes[l1].successors == [l2] and rm.lanes[r1].successors == [r2]
    assert GoalType.CHANGE_RIGHT in {g for g, _, _ in lane_templates(rm, l1)}
    assert GoalType.CHANGE_LEFT in {g for g, _, _ in lane_templates(rm, r1)}
    for lane in (l2, r2):
        assert {g for g, _, _ in lane_templates(rm, lane)} & {GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT} == set()
    # NGSIM-style lane numbers when the lanelets carry none: 1 + the lanes to the left (solid or dashed)
    assert [rm.lanes[i].number for i in (l1, r1, l2, r2)] == [1, 2, 1, 2]


# ---------------------------------------------------------------------- coordinates and projectors
@pytest.fixture(scope='module')
def placed(folder):
    """The fork twin written at a real origin (Karlsruhe), with and without local_x / local_y."""
    b = LaneletBuilder((49.0, 8.4))
    ref = lb.reference(0.0, 0.0, 0.3, [('line', 100.0), ('arc', 1.0 / 200.0, np.radians(40.0))])
    lines = [b.way(lb.offset(ref, -WIDTH * j), j == 1) for j in range(3)]
    b.lanelet(lines[0], lines[1])
    b.lanelet(lines[1], lines[2])
    path = b.write(folder / 'placed.osm')
    text = path.read_text()
    stripped = folder / 'placed_latlon.osm'
    stripped.write_text(re.sub(r'\s*<tag k="local_[xy]" v="[^"]*" />', '', text))
    assert 'local_x' in text and 'local_x' not in stripped.read_text()
    return path, stripped


def test_map_lanelet2_local_xy_and_projectors(placed):
    """local_x / local_y are used where the nodes carry them (whatever the projector); without them lat/lon
    are projected: UTM at the writer's origin gives the map frame back within 1 mm, LocalCartesian (a
    different projection) the same lengths within 0.2 m; Local and the projectors lanelet2 lacks are refused."""
    path, stripped = placed
    local = RoadMap.load(path)
    assert np.allclose(local.lanes[0].centre[0], [-1.75 * np.sin(-0.3), -1.75 * np.cos(0.3)], atol=1e-4)
    assert np.allclose(local.lanes[0].width, WIDTH, atol=1e-3)
    again = RoadMap.load(path, projector='LocalCartesian', origin_lat=10.0, origin_lon=10.0)
    assert all(np.array_equal(la.centre, lb_.centre) for la, lb_ in zip(local.lanes, again.lanes, strict=True))
    # placeholder lat/lon (all 0, as some Local-projector maps have): the bounds still come out as written
    zero = path.with_name('placed_zero.osm')
    zero.write_text(re.sub(r'lat="[^"]*" lon="[^"]*"', 'lat="0" lon="0"', path.read_text()))
    zeroed = RoadMap.load(zero)
    assert all(np.array_equal(la.centre, lz.centre) for la, lz in zip(local.lanes, zeroed.lanes, strict=True))
    for name in ('LocalCartesianUTM', 'UTM'):
        utm = RoadMap.load(stripped, projector=name, origin_lat=49.0, origin_lon=8.4)
        for la, lu in zip(local.lanes, utm.lanes, strict=True):
            assert np.abs(la.centre[[0, -1]] - lu.centre[[0, -1]]).max() < 1e-3, name
    enu = RoadMap.load(stripped, projector='LocalCartesian', origin_lat=49.0, origin_lon=8.4)
    # east-north-up at the origin: UTM's grid is rotated against it (convergence) and scaled (0.9996)
    assert np.hypot(*enu.lanes[0].centre[0]) < 2.0 and abs(enu.lanes[0].length - local.lanes[0].length) < 0.2
    with pytest.raises(MapError, match="map_projector is 'Local' but no node carries local_x"):
        RoadMap.load(stripped)
    for name in ('MGRS', 'TransverseMercator'):
        with pytest.raises(MapError, match=f"'{name}' is not offered by lanelet2"):
            RoadMap.load(stripped, projector=name)
    # the typed config carries them to the Predictor; bad names stop at the config
    cfg = PredictorConfig(map_path=str(stripped), map_projector='LocalCartesianUTM', map_origin_lat=49.0,
                          map_origin_lon=8.4, method='cv')
    from flash_ros.map.roadmap import load_for_config
    rm = load_for_config(cfg)
    assert np.abs(rm.lanes[1].centre[0] - local.lanes[1].centre[0]).max() < 1e-3
    assert Predictor(PredictorConfig(map_path=str(stripped), map_projector='UTM', map_origin_lat=49.0,
                                     map_origin_lon=8.4)).roadmap.lanes[0].length == pytest.approx(
        local.lanes[0].length, abs=1e-3)
    with pytest.raises(ConfigError, match="map_projector 'MGRS' is not offered"):
        from_flat({'map_projector': 'MGRS'})
    with pytest.raises(ConfigError, match=r'map_origin_lat=91.0 is outside'):
        from_flat({'map_origin_lat': 91.0})


def test_map_lanelet2_errors_name_the_lanelet_way_or_node(folder, placed):
    path, _ = placed
    text = path.read_text()
    # one node without local_x / local_y while the others have them
    first = re.search(r'<node id="(\d+)"', text).group(1)
    mixed = folder / 'mixed.osm'
    mixed.write_text(re.sub(rf'(<node id="{first}".*?)\s*<tag k="local_x"[^>]*/>\s*<tag k="local_y"[^>]*/>',
                            r'\1', text, count=1, flags=re.S))
    with pytest.raises(MapError, match=f'node {first} has no local_x / local_y while'):
        RoadMap.load(mixed)
    bad_x = folder / 'bad_x.osm'
    bad_x.write_text(text.replace('<tag k="local_x" v="', '<tag k="local_x" v="abc', 1))
    with pytest.raises(MapError, match=r"node \d+: local_x 'abc[-0-9.]*' is not a number"):
        RoadMap.load(bad_x)
    # a lanelet whose way is missing: lanelet2's own error, naming both
    way = re.search(r'<way id="(\d+)"', text).group(1)
    missing = folder / 'missing_way.osm'
    missing.write_text(re.sub(rf'<way id="{way}".*?</way>', '', text, count=1, flags=re.S))
    with pytest.raises(MapError, match=f'Lanelet2 reports .*nonexistent member {way}'):
        RoadMap.load(missing)
    for tags, what in (({'lane_type': 'ramp'}, r"lanelet \d+: lane_type 'ramp' is not one of"),
                       ({'subtype': 'crosswalk'}, 'no lanelet is passable by vehicles')):
        b = LaneletBuilder()
        b.lanelet(b.way([(0, 0), (50, 0)], False), b.way([(0, -WIDTH), (50, -WIDTH)], False), **tags)
        with pytest.raises(MapError, match=what):
            RoadMap.load(b.write(folder / 'tags.osm'))
    b = LaneletBuilder()
    b.lanelet(b.way([(0, 0)], False), b.way([(0, -WIDTH), (50, -WIDTH)], False))
    with pytest.raises(MapError, match=r'lanelet \d+: a bound has fewer than 2 nodes \(left bound way \d+, right'):
        RoadMap.load(b.write(folder / 'one_node.osm'))
    b = LaneletBuilder()
    b.lanelet(b.way([(0, 0), (0, 0)], False), b.way([(0, -WIDTH), (0, -WIDTH)], False))
    with pytest.raises(MapError, match=r'lanelet \d+: zero length \(left bound way'):
        RoadMap.load(b.write(folder / 'zero_length.osm'))
    with pytest.raises(MapError, match=r"unknown map format '.xml': expected .xodr \(OpenDRIVE\) or .osm"):
        RoadMap.load(folder / 'map.xml')
    with pytest.raises(MapError, match='Lanelet2 file not found'):
        RoadMap.load(folder / 'nope.osm')
    broken = folder / 'broken.osm'
    broken.write_text(text[:300])
    with pytest.raises(MapError, match='broken.osm: not readable XML'):
        RoadMap.load(broken)


def test_map_lanelet2_bidirectional_lanelet_gives_both_directions(folder):
    """A lanelet tagged one_way=no is a lane each way (vehicles may drive it in both directions); a bicycle
    lanelet is skipped, and RoadMap.skipped says why."""
    b = LaneletBuilder()
    b.lanelet(b.way([(0, 0), (80, 0)], False), b.way([(0, -WIDTH), (80, -WIDTH)], False), one_way='no',
              subtype='road', location='urban')
    bike = b.lanelet(b.way([(0, -WIDTH), (80, -WIDTH)], False), b.way([(0, -5.0), (80, -5.0)], False),
                     subtype='road', **{'participant:bicycle': 'yes'})
    rm = RoadMap.load(b.write(folder / 'both_ways.osm'))
    assert rm.skipped == [f'{folder}/both_ways.osm: lanelet {bike.id} (subtype road, participant:bicycle=yes: '
                          'not passable by vehicles)']
    assert len(rm.lanes) == 2 and [ln.along for ln in rm.lanes] == [True, False]
    assert np.allclose(rm.lanes[0].centre[[0, -1]], [[0, -1.75], [80, -1.75]])
    assert np.allclose(rm.lanes[1].centre[[0, -1]], [[80, -1.75], [0, -1.75]])


# ---------------------------------------------------------------------- bundled NGSIM site maps
@pytest.mark.parametrize('site', ['i80', 'us101'])
def test_map_lanelet2_site_map_is_the_opendrive_twin(site):
    """config/maps/<site>.osm: the lanes of <site>.xodr with the same NGSIM numbers, types, neighbours,
    successors and goal types, local_x / local_y on every node, well under 1 MB."""
    xodr, osm = site_map_path(site), site_map_path(site, '.osm')
    assert osm.stat().st_size < 100_000 and osm.read_text().count('local_x') == osm.read_text().count('<node')
    a, b = RoadMap.for_site(site), RoadMap.load(osm, origin=(0.0, 0.0))
    assert xodr.suffix == '.xodr' and b.source == str(osm)
    pairs = match_lanes(a, b)
    for i, j in enumerate(pairs):
        la, lo = a.lanes[i], b.lanes[j]
        assert (la.number, la.type) == (lo.number, lo.type), (la, lo)
        assert [pairs[k] if k >= 0 else -1 for k in (la.left, la.right)] == [lo.left, lo.right], (la, lo)
        assert sorted(pairs[k] for k in la.successors) == sorted(lo.successors), (la, lo)
        assert goal_types(a, i) == goal_types(b, j), (la, lo)
        assert np.abs(a.width_at(i, la.length / 2) - b.width_at(j, lo.length / 2)) < 0.05


REAL = {'i80': 'i80/i80_0400-0415_scene_200veh_10s.csv.gz', 'us101': 'us101/us101_subset_0750am-0805am.csv.gz'}


@pytest.mark.parametrize('site', ['i80', 'us101'])
def test_map_lanelet2_site_predictions_match_opendrive_on_real_frames(site, shared_ngsim, model):
    """Real NGSIM frames (the I-80 200-vehicle scene, the US-101 subset from its first frame with 25
    vehicles), 3 s: the Predictor on the .osm and on the .xodr site map gives every agent the same goal
    types and most likely 5-s points within 0.2 m, at three frames."""
    from flash_ros.data.ngsim import frames, read_ngsim

    tracks = read_ngsim(shared_ngsim / REAL[site], site=site)
    maps = [RoadMap.for_site(site), RoadMap.load(site_map_path(site, '.osm'), origin=(0.0, 0.0))]
    preds = [Predictor(PredictorConfig(site=site), roadmap=rm, model=model) for rm in maps]
    checked, k = 0, -1
    for frame in frames(tracks.rows):
        if k < 0 and len(frame.objects) < 25:
            continue
        k += 1
        outs = [p.step(frame) for p in preds]
        if k in (10, 20, 30):
            pa, pb = best_points(outs[0]), best_points(outs[1])
            assert pa.keys() == pb.keys() and len(pa) >= 20
            miss = np.array([np.hypot(*(pa[i][0] - pb[i][0])) for i in pa])
            assert miss.max() < 0.2, (site, k, np.round(np.sort(miss)[-5:], 3))
            types = [sorted(o.table['goal_type'].tolist()) for o in outs]
            assert types[0] == types[1], (site, k)
            assert preds[0].last_fallback == preds[1].last_fallback
            checked += 1
        if k == 30:
            break
    assert checked == 3


@pytest.mark.ros
def test_map_lanelet2_installed_node_starts_on_the_site_osm(tmp_path, placed):
    """The installed predictor starts on the installed I-80 Lanelet2 map (map_path:=.../i80.osm) and stops
    on SIGINT; on a map whose nodes mix local and lat/lon coordinates it exits 1 naming the node."""
    import signal

    from node_support import NodeProcess, package_prefix

    osm = package_prefix() / 'share' / 'flash_ros' / 'config' / 'maps' / 'i80.osm'
    assert osm.is_file(), f'{osm}: not installed (setup.py data_files)'
    node = NodeProcess(tmp_path, '-p', f'map_path:={osm}', name='osm')
    try:
        node.wait_ready()
        assert f'map={osm}' in node.log(), node.log()
        node.wait_catching(signal.SIGINT)
        assert node.signal(signal.SIGINT, timeout=30.0) == 0, node.log()
    finally:
        node.close()
    text = placed[0].read_text()
    first = re.search(r'<node id="(\d+)"', text).group(1)
    bad = tmp_path / 'mixed.osm'
    bad.write_text(re.sub(rf'(<node id="{first}".*?)\s*<tag k="local_x"[^>]*/>\s*<tag k="local_y"[^>]*/>', r'\1',
                          text, count=1, flags=re.S))
    node = NodeProcess(tmp_path, '-p', f'map_path:={bad}', name='bad_osm')
    try:
        assert node.wait_exit(timeout=90.0) == 1
        log = node.log()
    finally:
        node.close()
    assert str(bad) in log and f'node {first} has no local_x / local_y' in log and 'Traceback' not in log, log


def test_map_lanelet2_utm_sized_local_coordinates(folder):
    """local_x / local_y of UTM size (500 km E, 5,500 km N, as some exporters write them): the same lanes as
    the road at (0, 0), in the auto local frame (the map's centre) within 1 mm, the same graph."""
    maps = []
    for x0, y0, name in ((0.0, 0.0, 'near'), (500_000.0, 5_500_000.0, 'far')):
        b = LaneletBuilder()
        ref = lb.reference(x0, y0, 0.7, [('line', 150.0), ('arc', -1.0 / 300.0, np.radians(25.0))])
        lines = [b.way(lb.offset(ref, -WIDTH * j), j == 1) for j in range(3)]
        b.lanelet(lines[0], lines[1])
        b.lanelet(lines[1], lines[2])
        maps.append(RoadMap.load(b.write(folder / f'{name}_utm.osm')))
    near, far = maps
    assert np.all(np.abs(far.origin - [500_000.0, 5_500_000.0]) < 1_000.0)
    for ln, lf in zip(near.lanes, far.lanes, strict=True):
        assert np.abs(ln.centre - (lf.centre + far.origin - [500_000.0, 5_500_000.0])).max() < 1e-3
        assert (ln.left, ln.right) == (lf.left, lf.right)
