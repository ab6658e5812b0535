"""The lane-change analysis (`evaluation/lanechange.py`, `benchmarks/analyse_lane_changes.py`): the manoeuvre of
each row, the oracle goal, the along / across split of an error, and the evaluator's `select` and `tap` hooks,
on hand-made rows and a synthetic lane change on a hand-built straight two-lane road."""

import numpy as np
import pytest

from flash_ros.config import PredictorConfig
from flash_ros.data import protocol as P
from flash_ros.evaluation import lanechange as L
from flash_ros.evaluation.evaluator import (
    EvaluationError,
    default_factory,
    evaluate_scenes,
    run_methods,
    scene_from_frames,
    scene_windows,
)
from flash_ros.frame import Frame, GoalType, empty_objects
from flash_ros.map.roadmap import Lane, RoadMap

ROAD = 2000.0
WIDTH = 3.5
SPEED = 25.0
#: the synthetic change: lane 2 (y = -1.75) to lane 1 (y = +1.75), a smoothstep over CHANGE_S from CHANGE_AT
CHANGE_AT, CHANGE_S, TRACK_S = 7.0, 4.0, 17.0


def two_lane_road() -> RoadMap:
    """Two straight 2-km lanes along x: NGSIM lane 1 (left, y = +1.75) and lane 2 (right, y = -1.75)."""
    def lane(i, y, number, left=-1, right=-1):
        return Lane(index=i, road='1', section=0, odr_id=-(i + 1), type='driving', number=number,
                    centre=np.array([[0.0, y], [ROAD, y]]), s=np.array([0.0, ROAD]), width=np.array([WIDTH, WIDTH]),
                    left=left, right=right)
    return RoadMap([lane(0, WIDTH / 2, 1, right=1), lane(1, -WIDTH / 2, 2, left=0)], source='two-lane test road')


def lateral(t):
    u = np.clip((t - CHANGE_AT) / CHANGE_S, 0.0, 1.0)
    return -WIDTH / 2 + WIDTH * u * u * (3 - 2 * u)


def lane_change_scene():
    """One car at 25 m/s changing from lane 2 to lane 1; Lane_ID flips when its front centre crosses y = 0."""
    t = np.round(np.arange(0.0, TRACK_S + 1e-9, 0.1), 3)
    x = 50.0 + SPEED * t
    y = lateral(t)
    vy = np.gradient(y, t)
    frames, lanes = [], []
    for k, tk in enumerate(t):
        o = empty_objects(1)
        o['id'], o['x'], o['y'], o['vx'], o['vy'] = 7, x[k], y[k], SPEED, vy[k]
        o['yaw'] = np.arctan2(vy[k], SPEED)
        o['length'], o['width'], o['class'] = 4.5, 1.8, 2
        frames.append(Frame(float(tk), o))
        front = y[k] + 2.25 * np.sin(o['yaw'][0])
        lanes.append(1 if front > 0 else 2)
    return scene_from_frames(frames, name='synthetic change', site='i80', data='synthetic',
                             lanes=np.array(lanes, np.int16))


# --------------------------------------------------------------------------- the along / across split

def test_path_components_split_a_known_error_along_and_across_a_straight_path():
    heading = np.radians(30.0)
    u, nrm = np.array([np.cos(heading), np.sin(heading)]), np.array([-np.sin(heading), np.cos(heading)])
    s = 20.0 * np.arange(1, 26)[:, None] * 0.2
    true = (s * u)[None]
    valid = np.ones((1, 25), bool)
    pred = true + 1.5 * u - 0.4 * nrm  # 1.5 m ahead, 0.4 m right of the truth
    along, across = L.path_components(pred, true, valid, np.zeros((1, 2)), np.array([0.0]))  # heading at t ignored
    np.testing.assert_allclose(along, 1.5, atol=1e-12)
    np.testing.assert_allclose(across, -0.4, atol=1e-12)


def test_path_components_follow_the_true_path_not_the_heading_at_t():
    # a 90-degree left arc of radius 100 m at 20 m/s: at 5 s the path heads 57 degrees left of the start
    r, v = 100.0, 20.0
    ang = v * 0.2 * np.arange(1, 26) / r
    true = np.stack([r * np.sin(ang), r * (1 - np.cos(ang))], axis=-1)[None]
    tangent = np.stack([np.cos(ang), np.sin(ang)], axis=-1)[None]
    normal = np.stack([-np.sin(ang), np.cos(ang)], axis=-1)[None]
    pred = true + 2.0 * tangent + 0.5 * normal
    valid = np.ones((1, 25), bool)
    along, across = L.path_components(pred, true, valid, np.zeros((1, 2)), np.array([0.0]))
    # a centred chord's direction is the tangent's to O(chord^2) (4 m here: 1e-4 rad); at 5 s the chord is
    # one-sided, 4.6-5 s: the tangent at 4.8 s, delta = 0.04 rad before the last point's on this 100-m radius
    np.testing.assert_allclose(along[0, :4], 2.0, atol=1e-3)
    np.testing.assert_allclose(across[0, :4], 0.5, atol=1e-3)
    delta = ang[-1] - ang[-2]
    assert along[0, 4] == pytest.approx(2.0 * np.cos(delta) - 0.5 * np.sin(delta), abs=1e-9)
    assert across[0, 4] == pytest.approx(2.0 * np.sin(delta) + 0.5 * np.cos(delta), abs=1e-9)
    err = np.linalg.norm((pred - true)[:, P.HORIZON_INDEX], axis=-1)
    np.testing.assert_allclose(along ** 2 + across ** 2, err ** 2, rtol=1e-12)
    # the heading at t would call 1.95 m of the 5-s error across-track
    d = (pred - true)[0, -1]
    assert abs(d[1]) > 1.9


def test_path_components_at_a_standstill_and_past_the_track_end():
    true = np.zeros((1, 25, 2))
    valid = np.ones((1, 25), bool)
    valid[0, 15:] = False  # the future ends at 3 s
    true[0, 15:] = np.nan
    pred = np.zeros((1, 25, 2))
    pred[..., 1] = 1.0  # 1 m to the left of a car standing still, heading +y: 1 m ahead
    along, across = L.path_components(pred, true, valid, np.zeros((1, 2)), np.array([np.pi / 2]))
    np.testing.assert_allclose(along[0, :3], 1.0, atol=1e-12)
    np.testing.assert_allclose(across[0, :3], 0.0, atol=1e-12)
    assert np.isnan(along[0, 3:]).all() and np.isnan(across[0, 3:]).all()
    with pytest.raises(L.LaneChangeError, match='path_directions'):
        L.path_components(pred, true[:, :24], valid, np.zeros((1, 2)), np.zeros(1))


# --------------------------------------------------------------------------- the manoeuvre and the oracle goal

def _rows(lanes, vehicle=1, frame0=0):
    rows = np.zeros(len(lanes), [('period', '<i4'), ('vehicle', '<i4'), ('frame', '<i4'), ('lane', '<i2')])
    rows['vehicle'], rows['frame'], rows['lane'] = vehicle, frame0 + np.arange(len(lanes)), lanes
    return rows


def test_change_rows_name_target_crossing_and_direction():
    rows = np.concatenate([_rows([2] * 100 + [1] * 100), _rows([3] * 60 + [4] * 60, vehicle=2)])
    c = L.change_rows(rows, 'i80')
    np.testing.assert_array_equal(c.change, P.behaviour_labels(rows, 'i80'))
    assert not c.change[59] and c.change[60] and c.change[139] and not c.change[140]
    assert c.target[60] == 1 and c.source[60] == 2 and c.crossing[60] == 100 and not c.crossed[60]
    assert c.direction[60] == 1  # 2 -> 1: to the left
    assert c.target[120] == 1 and c.source[120] == 2 and c.crossing[120] == 100 and c.crossed[120]
    np.testing.assert_allclose(c.tau(rows['frame'][[60, 100, 120]], np.array([60, 100, 120])), [-4.0, 0.0, 2.0])
    v2 = 200 + 30
    assert c.target[v2] == 4 and c.crossing[v2] == 60 and c.direction[v2] == -1
    assert c.crossing[10] == -1 and np.isnan(c.tau(np.array([10]), np.array([10])))[0]


def test_change_rows_count_the_us101_auxiliary_and_ramp_lanes_as_one():
    rows = _rows([5] * 60 + [6] * 60 + [8] * 60)
    c = L.change_rows(rows, 'us101')
    assert c.change[70] and c.target[30] == 6 and c.crossing[30] == 60
    assert not c.change[170]  # 6 -> 8 is the same label lane


def test_oracle_goal_is_the_change_into_the_target_lane_then_its_follow_goal():
    types = np.array([[GoalType.FOLLOW_LANE, GoalType.FOLLOW_OFFSET, GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT]] * 4)
    lanes = np.array([[2, 2, 1, 3]] * 4)
    valid = np.ones((4, 4), bool)
    valid[3, 2] = False
    col = L.oracle_goal(lanes, types, valid, target=np.array([1, 3, 2, 1]), crossed=np.array([False, False, True,
                                                                                               False]))
    # into lane 1 and lane 3: the changes; crossed into 2: its follow goal (never the offset); lane 1 gone: none
    np.testing.assert_array_equal(col, [2, 3, 0, -1])
    only_offset = L.oracle_goal(np.array([[2]]), np.array([[GoalType.FOLLOW_OFFSET]]), np.ones((1, 1), bool),
                                target=np.array([2]), crossed=np.array([True]))
    assert only_offset[0] == -1
    with pytest.raises(L.LaneChangeError, match='oracle_goal'):
        L.oracle_goal(lanes, types[:, :3], valid, target=np.zeros(4), crossed=np.zeros(4, bool))


def test_goal_lanes_read_the_destination_from_the_goal_id():
    numbers = np.array([1, 2, 6, 8])
    got = L.goal_lanes(np.array([[0, 4 + 1, 8, 12 + 2, 0xFFFFFFFF, -1]]), numbers, 'us101')
    np.testing.assert_array_equal(got, [[1, 2, 6, 6, -1, -1]])


def test_first_above_interpolates_and_says_never():
    taus = np.array([-2.0, -1.0, 0.0, 1.0])
    assert L.first_above(taus, np.array([0.1, 0.3, 0.7, 0.9])) == pytest.approx(-0.5)
    assert L.first_above(taus, np.array([np.nan, 0.6, 0.7, 0.9])) == -1.0
    assert np.isnan(L.first_above(taus, np.array([0.1, 0.2, 0.3, 0.4])))


# --------------------------------------------------------------------------- the synthetic lane change

@pytest.fixture(scope='module')
def change_run():
    rm = two_lane_road()
    scene = lane_change_scene()
    cfg = PredictorConfig()
    factory = default_factory(cfg, roadmap=rm)
    col = L.Collector(roadmap=rm)
    picked = evaluate_scenes([scene], factory=factory, split='all', stride=10, progress=False,
                             select=lambda s, w: w.change, tap=col)
    whole = evaluate_scenes([scene], factory=factory, split='all', stride=10, progress=False)
    return rm, scene, cfg, col, picked, whole


def test_select_scores_the_change_windows_exactly_as_the_whole_run(change_run):
    _, scene, _, _, picked, whole = change_run
    wins = scene_windows(scene, 'all', 10)
    assert wins.change.sum() >= 6 and (~wins.change).sum() >= 3
    assert len(picked.windows[0]) == int(wins.change.sum())
    for m in ('flash', 'cv', 'da'):
        np.testing.assert_array_equal(picked.scores[m].ml, whole.scores[m].ml[wins.change])
    assert picked.report()['strata']['change_lane'] == whole.report()['strata']['change_lane']


def test_the_oracle_of_a_synthetic_change_is_change_left_then_follow_lane(change_run):
    _, scene, _, col, picked, _ = change_run
    w = picked.windows[0]
    taken = col.taken(picked)
    ctx = L.change_rows(scene.rows, scene.site)
    tau = ctx.tau(scene.rows['frame'][w.row], w.row)
    before, after = tau < 0, tau >= 0
    assert before.sum() >= 3 and after.sum() >= 3
    assert (taken.oracle_type[before] == GoalType.CHANGE_LEFT).all()
    assert (taken.oracle_type[after] == GoalType.FOLLOW_LANE).all()
    assert (ctx.target[w.row] == 1).all()
    # the oracle's trajectory ends in lane 1 (y = +1.75) for every window at least 2 s before the crossing
    early = tau <= -2.0
    assert early.any()
    assert np.all(np.abs(taken.oracle[early, -1, 1] - WIDTH / 2) < 0.6)
    # its error across the true path is far smaller than that of staying in lane 2 (CV) ...
    args = (w.true[early], w.valid[early], w.start[early], w.heading[early])
    along_or, across_or = L.path_components(taken.oracle[early], *args)
    along_cv, across_cv = L.path_components(taken.ml['cv'][early], *args)
    assert np.all(np.abs(across_cv[:, -1]) > 2.5) and np.all(np.abs(across_or[:, -1]) < 0.5 * np.abs(across_cv[:, -1]))
    # ... and its error along it is the change expert's: at 25 m/s with nobody in view it slows down (the
    # replica's change-lane habit), 12 m short of the truth at 5 s, where CV is exact
    assert np.all(along_or[:, -1] < -8.0) and np.all(np.abs(along_cv[:, -1]) < 0.5)
    # the most likely trajectory as the evaluator scored it
    ml_err = P.horizon_errors(taken.ml['flash'], w.true, w.valid)
    np.testing.assert_allclose(ml_err, picked.scores['flash'].ml, atol=1e-9, equal_nan=True)
    assert (taken.ml_is_oracle == (taken.ml_type == taken.oracle_type)).all()


def test_recognition_reruns_the_protocol_and_agrees_with_the_scored_windows(change_run):
    rm, scene, cfg, col, picked, _ = change_run
    w = picked.windows[0]
    ctx = L.change_rows(scene.rows, scene.site)
    events = L.events_of(scene, w, ctx)
    assert [(e.vehicle, e.source, e.target) for e in events] == [(7, 2, 1)]
    taus = np.arange(-4.0, 3.01, 0.5)
    cur = L.recognition(scene, events, ctx, cfg, taus=taus, isolate=False, roadmap=rm)
    assert cur.shape == (1, taus.size) and np.isfinite(cur).all()
    taken = col.taken(picked)
    tau_w = ctx.tau(scene.rows['frame'][w.row], w.row)
    matched = 0
    for j, tw in enumerate(tau_w):
        k = np.flatnonzero(np.isclose(taus, tw))
        if k.size:
            assert cur[0, k[0]] == taken.p_oracle[j]
            matched += 1
    assert matched >= 2
    # recognised before the crossing (a clean, fast change), and the posterior after it stays high
    assert L.first_above(taus, cur[0]) < 0.0
    assert cur[0, taus >= 0.5].min() > 0.5


def test_windows_take_and_the_tap_say_what_is_wrong():
    scene = lane_change_scene()
    wins = scene_windows(scene, 'all', 10)
    with pytest.raises(EvaluationError, match='Windows.take'):
        wins.take(np.ones(len(wins) + 1, bool))
    with pytest.raises(EvaluationError, match='jobs=2'):
        run_methods(scene, wins, ['cv'], default_factory(PredictorConfig(), roadmap=two_lane_road()),
                    mode='protocol', jobs=2, tap=lambda m, sel, out: None)


def _steady(predictor, speed):
    """Step a car at `speed` in lane 2 for 3 s; (change-left, follow-lane) distances along x at 5 s."""
    predictor.reset()
    o = empty_objects(1)
    o['id'], o['y'], o['vx'], o['length'], o['width'], o['class'] = 1, -WIDTH / 2, speed, 4.5, 1.8, 2
    for k in range(31):
        o['x'] = 100.0 + speed * 0.1 * k
        out = predictor.step(Frame(0.1 * k, o.copy()))
    t = out.table
    end = {int(g): t['x'][t['goal'] == g][-1] - o['x'][0] for g in np.unique(t['goal'])}
    return end[0], end[4]  # goal ids: 4 x the destination lane's index


def test_routed_model_gives_the_change_rows_another_profile_and_leaves_the_follow_rows():
    from flash_ros.predictor import Predictor
    from flash_ros.profiles.experts import ProfileModel
    rm, model = two_lane_road(), ProfileModel.load()
    shipped = _steady(Predictor(PredictorConfig(), roadmap=rm, model=model), 25.0)
    got = {c: _steady(Predictor(PredictorConfig(), roadmap=rm, model=L.RoutedModel(model, change=c)), 25.0)
           for c in L.CHANGE_PROFILES}
    assert got['expert'] == shipped
    assert all(g[1] == shipped[1] for g in got.values())  # follow rows untouched
    assert got['change_f0'] == shipped  # nobody in view: the same expert
    assert shipped[0] < 5 * 25.0 - 8.0  # the change expert slows a 25-m/s changer down (test above)
    assert got['follow_f0'][0] == pytest.approx(shipped[1], abs=0.3)  # as the context-free follow goal
    assert got['cv'][0] == pytest.approx(5 * 25.0, abs=0.3)  # 125 m along a path 0.05 m longer than x
    with pytest.raises(L.LaneChangeError, match='RoutedModel'):
        L.RoutedModel(model, change='dream')
    with pytest.raises(EvaluationError, match='model is for the default factory'):
        evaluate_scenes([lane_change_scene()], factory=default_factory(PredictorConfig(), roadmap=rm), split='all',
                        model=model, progress=False)
