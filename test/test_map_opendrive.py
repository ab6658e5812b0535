"""Maps unlike NGSIM's: small OpenDRIVE maps built with scenariogeneration (test/map_builders.py) and, for
the curve, two-way, LHT, fork and merge maps, their Lanelet2 twins built with the lanelet2 API
(test/lanelet2_builders.py); synthetic vehicles driven along lane centres through the real Predictor
(bundled experts).

Asserted per map and format: no CV fallback, the most likely 5-s point within 1 m of the vehicle's own
lane route (lateral distance to that route's centre line), EXIT goals before forks, unique goal ids.
"""

from __future__ import annotations

import lanelet2_builders as lb
import map_builders as mb
import numpy as np
import pytest

from flash_ros.config import GoalConfig, PredictorConfig
from flash_ros.frame import OBJECT_DTYPE, Frame, GoalType
from flash_ros.map.goals import lane_templates, tables_for
from flash_ros.map.roadmap import MapError, RoadMap
from flash_ros.predictor import Predictor

WIDTH = mb.WIDTH

FORMATS = ['xodr', 'osm']
SPEED = 20.0
HISTORY = 3.0
DT = 0.1
#: the wire's x, y as float64 (issue 16 moves OBJECT_DTYPE there); every other field as on the wire
OBJECT_DTYPE64 = np.dtype([(n, '<f8' if n in ('x', 'y') else OBJECT_DTYPE[n]) for n in OBJECT_DTYPE.names])


@pytest.fixture(scope='module')
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp('maps')


@pytest.fixture(scope='module')
def model():
    from flash_ros.profiles.experts import ProfileModel
    return ProfileModel.load(None)


def route(rm: RoadMap, lanes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Dense centre line (local frame) of a lane sequence and its arc length."""
    pts = np.concatenate([rm.centreline(i, spacing=0.5)[0] for i in lanes])
    keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-6]
    pts = pts[keep]
    return pts, np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]


def along(pts: np.ndarray, s_cum: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and headings at arc lengths s of a dense polyline."""
    k = np.clip(np.searchsorted(s_cum, s, side='right') - 1, 0, len(pts) - 2)
    d = pts[k + 1] - pts[k]
    n = np.hypot(*d.T)
    p = pts[k] + ((s - s_cum[k]) / n)[:, None] * d
    return p, np.arctan2(d[:, 1], d[:, 0])


def through_chain(rm: RoadMap, lane: int, branch: int | None = None) -> list[int]:
    """The lane and its successors (the widest one at a fork, or `branch` where it is a successor)."""
    out = [lane]
    while rm.lanes[out[-1]].successors:
        succ = rm.lanes[out[-1]].successors
        nxt = branch if branch in succ else max(succ, key=lambda i: (rm.lanes[i].left >= 0) + (rm.lanes[i].right >= 0))
        if nxt in out:
            break
        out.append(nxt)
    return out


def lateral_miss(pts: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Distance of points p (n, 2) from a polyline (nearest segment)."""
    a, b = pts[:-1], pts[1:]
    ab = b - a
    t = np.clip(np.einsum('nij,ij->ni', p[:, None] - a[None], ab) / np.einsum('ij,ij->i', ab, ab), 0.0, 1.0)
    return np.hypot(*(a[None] + t[..., None] * ab[None] - p[:, None]).transpose(2, 0, 1)).min(axis=1)


def builder_of(name: str, fmt: str):
    """The OpenDRIVE builder `name` of map_builders, or its Lanelet2 twin."""
    return getattr(mb, name) if fmt == 'xodr' else lb.TWINS[name]


def lane_from(rm: RoadMap, start, end_y: float | None = None) -> int:
    """The lane whose centre line starts nearest `start` (x, y) [m] (of those ending nearest `end_y`, if given)."""
    d = [np.hypot(*(ln.centre[0] - start)) + (0.0 if end_y is None else abs(ln.centre[-1, 1] - end_y))
         for ln in rm.lanes]
    assert min(d) < 0.2, (start, min(d))
    return int(np.argmin(d))


def same_way(rm: RoadMap, a: int, b: int) -> bool:
    """Whether lanes a and b run the same way where they lie side by side (b's middle projected onto a)."""
    p, hb = rm.point_at(np.array([b]), np.array([rm.lanes[b].length / 2]))
    s, _ = rm.frenet(np.array([a]), p[:, 0], p[:, 1])
    _, ha = rm.point_at(np.array([a]), s)
    return bool(abs((ha[0] - hb[0] + np.pi) % (2 * np.pi) - np.pi) < np.pi / 2)


def drive(path, model, vehicles, *, origin='auto', shift=(0.0, 0.0), frames=None, routes=None):
    """Run the Predictor on vehicles [(lane chain, s at the last frame)] at SPEED for HISTORY s.

    Positions are built in the map's local frame and sent in map coordinates (+ origin + shift as float64);
    `routes` (dense centre lines, e.g. of another map of the same road) replace the lane chains' own.
    Returns (predictor, roadmap, last Predictions, routes, fallbacks per frame, heading-gated per frame).
    """
    pred = Predictor(PredictorConfig(map_path=str(path), map_origin=origin), model=model)
    rm = pred.roadmap
    routes = routes or [route(rm, chain) for chain, _ in vehicles]
    n = len(vehicles)
    fallbacks, gated, out = [], [], None
    steps = int(round(HISTORY / DT)) + 1 if frames is None else frames
    for k in range(steps):
        t = k * DT
        objs = np.zeros(n, dtype=OBJECT_DTYPE64)
        for i, ((pts, s_cum), (_, s_end)) in enumerate(zip(routes, vehicles, strict=True)):
            s = np.array([s_end - SPEED * (HISTORY - t)])
            p, h = along(pts, s_cum, s)
            mx, my = rm.to_map(p[:, 0], p[:, 1])
            objs[i] = (i + 1, mx[0] + shift[0], my[0] + shift[1], 0.0, h[0], SPEED * np.cos(h[0]),
                       SPEED * np.sin(h[0]), 4.5, 1.8, 2)
        out = pred.step(Frame(t, objs))
        fallbacks.append(pred.last_fallback)
        gated.append(pred.last_heading_off)
    return pred, rm, out, routes, fallbacks, gated


def five_second_miss(pred, rm, out, routes) -> np.ndarray:
    """Lateral distance of each vehicle's most likely 5-s point from its own route [m]."""
    best = out.most_likely()
    miss = []
    for i, (pts, _) in enumerate(routes):
        rows = best[best['id'] == i + 1]
        last = rows[np.argmax(rows['t'])]
        assert last['t'] == pytest.approx(5.0)
        lx, ly = rm.to_local(float(last['x']), float(last['y']))
        miss.append(lateral_miss(pts, np.array([[lx, ly]]))[0])
    return np.array(miss)


def assert_unique_ids(rm: RoadMap) -> None:
    t = tables_for(rm, GoalConfig())
    for lane in range(len(rm.lanes)):
        ids = [g for _, g, _ in lane_templates(rm, lane)]
        assert len(ids) == len(set(ids)), f'lane {lane}: ids {ids}'
    # ids name the route's end lane: injective over (end lane, variant)
    assert t.t_id.max() < 4 * len(rm.lanes)


# ---------------------------------------------------------------------- curves
@pytest.mark.parametrize('fmt', FORMATS)
@pytest.mark.parametrize('radius', [300.0, 600.0, 1000.0])
def test_map_curve_lane_keepers_stay_in_lane(folder, model, radius, fmt):
    """3 lanes on a 60-deg arc: 12 lane-keeping vehicles; every most likely 5-s point within 1 m of its lane
    (before issue 18: 6, 4 and 1 of 12 were 3.5-4 m out, one lane outward)."""
    path = builder_of('curve', fmt)(folder, radius=radius)
    rm = RoadMap.load(path)
    arc_start = 100.0
    vehicles = [([lane], arc_start + 20.0 + 40.0 * k) for lane in range(3) for k in range(4)]
    pred, rm, out, routes, fallbacks, _ = drive(path, model, vehicles)
    assert max(fallbacks) == 0
    miss = five_second_miss(pred, rm, out, routes)
    assert miss.max() < 1.0, f'R={radius}: 5-s lateral misses {np.round(miss, 2)}'
    assert_unique_ids(rm)


def test_map_curve_rollout_starts_steering_with_the_road(folder, model):
    """The FOLLOW_LANE rollout of a vehicle on the 300-m arc starts at the road's steering (L / R), so its
    lateral acceleration stays near v^2 / R instead of overshooting from zero; the bias sees ~no excess."""
    path = mb.curve(folder, radius=300.0)
    pred, rm, out, routes, _, _ = drive(path, model, [([1], 200.0)], frames=2)
    keys, traj = pred.last_trajectories
    rows = out.table[out.table['goal_type'] == GoalType.FOLLOW_LANE]
    gid = int(rows['goal'][0])
    k = int(np.flatnonzero((keys & np.uint64(0xFFFFFFFF)) == gid)[0])
    demand = SPEED ** 2 / (300.0 + 5.25)  # lane 2's centre radius on a left-turning arc: R + 5.25 m
    assert traj.lat_acc[k, 0] == pytest.approx(demand, rel=0.1)
    assert np.abs(traj.lat_acc[k] - demand).max() < 0.3 * demand
    assert traj.max_excess_lat_acc[k] < 0.3


# ---------------------------------------------------------------------- two-way, LHT
@pytest.mark.parametrize('fmt', FORMATS)
@pytest.mark.parametrize('name', ['two_way', 'lht'], ids=['rht', 'lht'])
def test_map_two_way_and_lht_no_fallback_own_lanes(folder, model, name, fmt):
    """2 + 2 lanes, traffic both ways (RHT, then LHT): every vehicle is on a lane of its own direction, none
    falls back to CV, the most likely 5-s point is within 1 m of its own lane."""
    path = builder_of(name, fmt)(folder)
    rm = RoadMap.load(path)
    assert len(rm.lanes) == 4 and sum(same_way(rm, 0, j) for j in range(4)) == 2
    # the lane right of the reference line's start runs along it under RHT, against it under LHT
    first = lane_from(rm, (0.0, -WIDTH / 2)) if name == 'two_way' else lane_from(rm, (0.0, WIDTH / 2))
    assert rm.lanes[first].centre[-1, 0] > 300.0
    vehicles = [([lane], s) for lane in range(4) for s in (90.0, 170.0, 250.0)]
    pred, rm, out, routes, fallbacks, gated = drive(path, model, vehicles)
    assert max(fallbacks) == 0 and max(gated) == 0
    miss = five_second_miss(pred, rm, out, routes)
    assert miss.max() < 1.0, np.round(miss, 2)
    # each vehicle's goals target lanes of its direction only
    for i, (chain, _) in enumerate(vehicles):
        lanes = set(out.table['goal'][out.table['id'] == i + 1] // 4)
        assert all(same_way(rm, chain[0], j) for j in lanes), (i, lanes)
    assert_unique_ids(rm)


def test_map_lane_at_heading_gate(folder):
    """A moving vehicle on the centre line heading the wrong way for the lane under it is off the map, not on
    the oncoming lane; a slow one (noisy heading) keeps the position-only lane."""
    rm = RoadMap.load(mb.two_way(folder))
    fwd = next(ln for ln in rm.lanes if ln.along and ln.odr_id == -1)
    p, h = rm.point_at(np.array([fwd.index]), np.array([50.0]))
    wrong = h + np.pi
    assert rm.lane_at(p[:, 0], p[:, 1], h, speed=[20.0])[0] == fwd.index
    assert rm.lane_at(p[:, 0], p[:, 1], wrong, speed=[20.0])[0] != fwd.index
    # on the centre line between the carriageways: the lane of the heading's direction
    centre = p + 1.7 * np.stack([-np.sin(h), np.cos(h)], axis=1)
    got = rm.lane_at(centre[:, 0], centre[:, 1], h, speed=[20.0])[0]
    assert got == fwd.index
    got = rm.lane_at(centre[:, 0], centre[:, 1], wrong, speed=[20.0])[0]
    assert got >= 0 and not rm.lanes[got].along
    # a lane pointing 100 deg off: moving -> -1, slow -> position fallback
    skew = h + np.radians(100.0)
    assert rm.lane_at(p[:, 0], p[:, 1], skew, speed=[20.0])[0] == -1
    assert rm.lane_at(p[:, 0], p[:, 1], skew, speed=[0.5])[0] == fwd.index


# ---------------------------------------------------------------------- forks, splits, drops
@pytest.mark.parametrize('fmt', FORMATS)
def test_map_fork_through_junction_exit_and_ramp(folder, model, fmt):
    """Road 1 (3 lanes) forks in a junction: 3 lanes straight on, the right lane also onto a 1-lane ramp; all
    lanes typed 'driving'. The right lane and the middle one have EXIT goals before the fork; a vehicle on
    the ramp is predicted within 1 m of it; through vehicles within 1 m of their lanes."""
    path = builder_of('fork', fmt)(folder)
    rm = RoadMap.load(path)
    key = {('1', -k): lane_from(rm, (0.0, -WIDTH * (k - 0.5))) for k in (1, 2, 3)}
    key[('101', -3)] = lane_from(rm, (200.0, -2.5 * WIDTH), end_y=-2.5 * WIDTH)
    key[('102', -1)] = lane_from(rm, (200.0, -2.5 * WIDTH), end_y=-13.8)
    key[('2', -3)] = lane_from(rm, (240.0, -2.5 * WIDTH))
    key[('3', -1)] = lane_from(rm, (238.37, -13.80))
    right, middle, ramp_c, ramp = key[('1', -3)], key[('1', -2)], key[('102', -1)], key[('3', -1)]
    assert set(rm.lanes[right].successors) == {key[('101', -3)], ramp_c}
    assert GoalType.EXIT in {g for g, _, _ in lane_templates(rm, right)}
    assert GoalType.EXIT in {g for g, _, _ in lane_templates(rm, middle)}
    assert GoalType.EXIT not in {g for g, _, _ in lane_templates(rm, key[('1', -1)])}
    assert GoalType.EXIT not in {g for g, _, _ in lane_templates(rm, key[('2', -3)])}  # past the fork
    # on the ramp the follow route is the exit (as on the NGSIM off-ramp), and no other goal
    assert {g for g, _, _ in lane_templates(rm, ramp)} == {GoalType.EXIT, GoalType.FOLLOW_OFFSET}
    vehicles = [(through_chain(rm, key[('1', lane)]), s) for lane in (-1, -2, -3) for s in (120.0, 170.0)]
    vehicles.append(([right, ramp_c, ramp], 200.0 + 38.0 + 30.0))  # on the ramp, 30 m past the junction
    pred, rm, out, routes, fallbacks, _ = drive(path, model, vehicles)
    assert max(fallbacks) == 0
    miss = five_second_miss(pred, rm, out, routes)
    assert miss.max() < 1.0, np.round(miss, 2)
    assert_unique_ids(rm)


def test_map_split_and_drop(folder, model):
    """An auxiliary lane opening in a lane section (2 -> 3 lanes) and a lane drop (3 -> 2): lane keepers
    within 1 m, no fallback, follow paths of the dropped lane blend into its neighbour without a jump."""
    for builder in (mb.split, mb.drop, mb.drop_linked):
        path = builder(folder)
        rm = RoadMap.load(path)
        starts = [ln.index for ln in rm.lanes if ln.section == 0]
        vehicles = [(through_chain(rm, lane), s) for lane in starts for s in (90.0, 150.0)]
        if builder is not mb.split:
            vehicles = [v for v in vehicles if rm.lanes[v[0][0]].odr_id != -3]  # the dropped lane must merge
        pred, rm, out, routes, fallbacks, _ = drive(path, model, vehicles)
        assert max(fallbacks) == 0, builder.__name__
        miss = five_second_miss(pred, rm, out, routes)
        assert miss.max() < 1.0, (builder.__name__, np.round(miss, 2))
        assert_unique_ids(rm)
    from flash_ros.map.goals import extract_goals

    # the dropped lane's follow path: uniform steps, ends on the neighbour (no 1.75 m jump), whether the
    # lane just ends or is linked to the neighbour it merges into
    for builder in (mb.drop, mb.drop_linked):
        rm = RoadMap.load(builder(folder))
        lane = next(ln.index for ln in rm.lanes if ln.section == 0 and ln.odr_id == -3)
        g = extract_goals(rm, _agent(rm, lane, 150.0), GoalConfig())
        own = g.path[np.isin(g.goal_type, (GoalType.FOLLOW_LANE, GoalType.ENTER)) & (g.lane == lane)]
        assert len(own) == 1, builder.__name__
        seg = np.diff(own[0], axis=0)
        step = np.hypot(*seg.T)
        assert np.all(np.abs(step - 1.0) < 0.07), (builder.__name__, step.max())
        turn = np.abs(np.diff(np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))))
        assert turn.max() < 0.05, (builder.__name__, turn.max())  # the linked 1.75 m jump turned it 0.84 rad
        # the change into the continuing neighbour is a goal of its own (the merge route has the +2 id)
        assert len(set(g.goal_id.tolist())) == len(g) >= 2, builder.__name__
        end = rm.lane_at(own[0, -1:, 0], own[0, -1:, 1])[0]
        assert end >= 0 and rm.lanes[end].odr_id == -2, builder.__name__


def _agent(rm: RoadMap, lane: int, s: float):
    from flash_ros.frame import AgentState
    p, h = rm.point_at(np.array([lane]), np.array([s]))
    return AgentState(id=np.array([1], np.uint32), x=p[:, 0], y=p[:, 1], yaw=h, speed=np.array([SPEED]),
                      accel=np.zeros(1), length=np.array([4.5]), width=np.array([1.8]), cls=np.array([2], np.uint8),
                      lane=np.array([lane]))


# ---------------------------------------------------------------------- coordinates
def test_map_utm_offsets_equal_the_unshifted_result(folder, model):
    """The same rotated road at (0, 0) and at UTM-like (500 km E, 5,500 km N): the predicted trajectories
    (float64, map frame) agree within 1 cm, with the auto origin (the map's centre) and a given one."""
    near = mb.rotated(folder, 0.0, 0.0, name='near')
    far = mb.rotated(folder, 500_000.0, 5_500_000.0, name='far')
    rm_far = RoadMap.load(far)
    assert np.all(np.abs(rm_far.origin - [500_000.0, 5_500_000.0]) < 1_000.0)
    # staggered: abreast vehicles are an exact tie of the features' front / side test, which rounding at
    # any offset may flip
    vehicles = [([lane], s + 11.0 * lane) for lane in range(3) for s in (100.0, 180.0)]
    base = drive(near, model, vehicles)
    for origin in ('auto', '500000,5500000'):
        res = drive(far, model, vehicles, origin=origin)
        for (p0, rm0), (p1, rm1) in (((base[0], base[1]), (res[0], res[1])),):
            k0, t0 = p0.last_trajectories
            k1, t1 = p1.last_trajectories
            assert np.array_equal(k0 & np.uint64(0xFFFFFFFF), k1 & np.uint64(0xFFFFFFFF))
            x0, y0 = rm0.to_map(t0.x, t0.y)
            x1, y1 = rm1.to_map(t1.x, t1.y)
            assert np.abs((x1 - 500_000.0) - x0).max() < 0.01
            assert np.abs((y1 - 5_500_000.0) - y0).max() < 0.01
        assert max(res[4]) == 0


def test_map_origin_auto_and_given(folder):
    near = RoadMap.load(mb.rotated(folder, 0.0, 0.0, name='near'))
    assert np.array_equal(near.origin, [0.0, 0.0])  # near its frame's origin: no shift
    far_path = mb.rotated(folder, 500_000.0, 5_500_000.0, name='far')
    given = RoadMap.load(far_path, origin=(500_000.0, 5_500_000.0))
    assert np.array_equal(given.origin, [500_000.0, 5_500_000.0])
    x, y = given.to_local(500_010.0, 5_500_000.0)
    assert (float(x), float(y)) == (10.0, 0.0)
    with pytest.raises(MapError, match='origin'):
        RoadMap.load(far_path, origin=('a', 1))


# ---------------------------------------------------------------------- unreadable roads
def test_map_constant_curvature_spiral_reads_as_arc(folder):
    """pyxodr divides by the curvature's rate of change: a spiral with curvStart == curvEnd is rewritten as
    the arc it is; the lanes equal those of the same road written with an arc."""
    arc = mb.curve(folder, radius=300.0)
    text = arc.read_text()
    assert '<arc curvature=' in text
    import re
    spiral = folder / 'spiral.xodr'
    spiral.write_text(re.sub(r'<arc curvature="([^"]+)"\s*/>', r'<spiral curvStart="\1" curvEnd="\1"/>', text))
    assert '<spiral' in spiral.read_text()
    a, b = RoadMap.load(arc), RoadMap.load(spiral)
    assert len(a.lanes) == len(b.lanes)
    for la, lo in zip(a.lanes, b.lanes, strict=True):
        assert np.allclose(la.centre[[0, -1]], lo.centre[[0, -1]], atol=1e-6)


def test_map_errors_name_the_road(folder):
    text = mb.curve(folder, radius=300.0).read_text()
    broken = folder / 'broken.xodr'
    broken.write_text(text.replace('rule="RHT"', 'rule="XYZ"', 1))
    with pytest.raises(MapError, match=r"road 1: rule 'XYZ'"):
        RoadMap.load(broken)
    missing = folder / 'missing.xodr'
    missing.write_text(text.replace('<link/>', '<link><successor elementType="road" elementId="77" '
                                    'contactPoint="start"/></link>', 1))
    with pytest.raises(MapError, match=r'road 1 .*missing road 77'):
        RoadMap.load(missing)


def test_map_junction_connecting_road_driven_against_its_reference_line(folder, model):
    """Connecting road 101 runs from road 2 back to road 1: eastbound traffic drives its left lanes against
    its reference line. The lane graph runs through the junction both ways (no dead ends), and vehicles
    crossing it either way are predicted within 1 m of their lanes without fallback."""
    path = mb.reversed_junction(folder)
    rm = RoadMap.load(path)
    key = {(ln.road, ln.odr_id): ln.index for ln in rm.lanes}
    for lane in (-1, -2):  # eastbound: road 1 right lanes -> 101 left lanes (against) -> road 2 right lanes
        c = key[('101', -lane)]
        assert rm.lanes[key[('1', lane)]].successors == [c] and not rm.lanes[c].along
        assert rm.lanes[c].successors == [key[('2', lane)]]
    for lane in (1, 2):  # westbound: road 2 left lanes -> 101 right lanes (along) -> road 1 left lanes
        c = key[('101', -lane)]
        assert rm.lanes[key[('2', lane)]].successors == [c] and rm.lanes[c].along
        assert rm.lanes[c].successors == [key[('1', lane)]]
    vehicles = [(through_chain(rm, key[('1', lane)]), 190.0 + 7.0 * k) for k, lane in enumerate((-1, -2))]
    vehicles += [(through_chain(rm, key[('2', lane)]), 190.0 + 7.0 * k) for k, lane in enumerate((1, 2))]
    pred, rm, out, routes, fallbacks, gated = drive(path, model, vehicles)
    assert max(fallbacks) == 0 and max(gated) == 0
    miss = five_second_miss(pred, rm, out, routes)
    assert miss.max() < 1.0, np.round(miss, 2)
    assert_unique_ids(rm)


@pytest.mark.parametrize('fmt', FORMATS)
def test_map_merge_through_junction_is_enter(folder, model, fmt):
    """A 1-lane ramp joins the right lane of a 3-lane road through a junction, every lane typed 'driving':
    the ramp's follow goal is ENTER (topology), the main lanes keep FOLLOW_LANE; ramp and main vehicles
    within 1 m of their routes, no fallback."""
    path = builder_of('merge', fmt)(folder)
    rm = RoadMap.load(path)
    key = {('1', -k): lane_from(rm, (0.0, -WIDTH * (k - 0.5))) for k in (1, 2, 3)}
    key[('101', -3)] = lane_from(rm, (200.0, -2.5 * WIDTH))
    key[('2', -3)] = lane_from(rm, (240.0, -2.5 * WIDTH))
    key[('3', -1)] = lane_from(rm, (56.741, -52.624))
    key[('102', -1)] = lane_from(rm, (201.63, -13.802))
    ramp, ramp_c, right = key[('3', -1)], key[('102', -1)], key[('2', -3)]
    assert sorted(rm.lanes[right].predecessors) == sorted([key[('101', -3)], ramp_c])
    assert rm.lanes[ramp].centre[0, 1] < -20.0  # the ramp comes in from the right
    for lane in (ramp, ramp_c):
        assert GoalType.ENTER in {g for g, _, _ in lane_templates(rm, lane)}
    for lane in (key[('1', -3)], right):
        assert {g for g, _, _ in lane_templates(rm, lane)} & {GoalType.ENTER, GoalType.EXIT} == set()
    vehicles = [([ramp, ramp_c, right], 120.0), ([ramp, ramp_c, right], 175.0)]
    vehicles += [(through_chain(rm, key[('1', lane)]), 150.0 + 9.0 * k) for k, lane in enumerate((-1, -2))]
    pred, rm, out, routes, fallbacks, _ = drive(path, model, vehicles)
    assert max(fallbacks) == 0
    miss = five_second_miss(pred, rm, out, routes)
    assert miss.max() < 1.0, np.round(miss, 2)
    assert_unique_ids(rm)


def test_map_curvature_steering_and_road_demand_units():
    """On a 250-m arc: the chord curvature is 1/R within 1 %, the initial steering L / R (or L r / v from a
    yaw rate), the road's lateral demand v^2 / R; on a straight path all zero."""
    from flash_ros.config import TrajectoryConfig
    from flash_ros.map.goals import chord_curvature
    from flash_ros.motion.trajectory import (
        Trajectories,
        initial_tan_steer,
        path_curvature,
        road_lateral_demand,
        time_grid,
    )

    r, h = 250.0, 1.0
    th = np.arange(221) * h / r
    arc = np.stack([r * np.sin(th), r * (1.0 - np.cos(th))], axis=1)  # turning left
    line = np.stack([np.arange(221) * h, np.zeros(221)], axis=1)
    k_arc = chord_curvature(arc, h)
    assert np.allclose(k_arc, 1.0 / r, rtol=0.01) and np.allclose(chord_curvature(line, h), 0.0)
    assert np.allclose(chord_curvature(arc[:, ::-1] * [1, 1], h)[5:-5], -1.0 / r, rtol=0.01)  # mirrored: right
    paths = np.stack([arc, line])
    kp = path_curvature(paths, np.full(2, h), np.arange(221)[None, :] * np.ones((2, 1)))
    assert np.allclose(kp[0], 1.0 / r, rtol=0.01) and np.allclose(kp[1], 0.0)
    wb = np.array([2.7, 2.7])
    assert np.allclose(initial_tan_steer(kp[:, 0], wb, np.array([20.0, 20.0])), [2.7 / r, 0.0], rtol=0.01)
    tan = initial_tan_steer(kp[:, 0], wb, np.array([20.0, 1.0]), yaw_rate=np.array([0.1, 0.1]))
    assert tan[0] == pytest.approx(2.7 * 0.1 / 20.0) and tan[1] == pytest.approx(0.0)  # too slow: path
    t = time_grid(TrajectoryConfig())
    v = np.full((2, len(t)), 20.0)
    z = np.zeros_like(v)
    traj = Trajectories(t, z, z, z, v, z, z, z, z, z, z, z)
    demand = road_lateral_demand(traj, kp, np.full(2, h))
    assert np.allclose(demand[0], 400.0 / r, rtol=0.01) and np.allclose(demand[1], 0.0)
