"""Evaluator scoring on the real I-80 scene: truth rows, windows, and scoring of prediction tables."""

import numpy as np
import pytest

from flash_ros.data import protocol as P
from flash_ros.evaluation import evaluator as E
from flash_ros.frame import PREDICTION_DTYPE, Predictions


@pytest.fixture(scope='module')
def i80_scene(shared_ngsim):
    scenes = E.scenes_from_ngsim(shared_ngsim / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz', site='i80')
    assert len(scenes) == 1
    return scenes[0]


def table_from_truth(scene, pos, shift=(0.0, 0.0), goals=((0, 1.0, 0.0),)):
    """Prediction table of frame `pos` that follows each vehicle's true future (plus a shift per goal).

    goals: (goal id, probability, extra lateral offset [m]) per goal. Steps 0.1 ... 5.0 s; future
    points the truth lacks are extrapolated flat (they are not scored).
    """
    f = scene.frame_no[pos]
    ids = scene.frames[pos].objects['id'].astype(np.int64)
    idx = np.flatnonzero(scene.rows['frame'] == f)
    idx = idx[np.isin(scene.rows['vehicle'][idx], ids)]
    at, ok = P.lookup(scene.rows, idx, np.arange(1, 51))
    xs = np.where(ok, scene.rows['x'][at], scene.rows['x'][idx][:, None])
    ys = np.where(ok, scene.rows['y'][at], scene.rows['y'][idx][:, None])
    parts = []
    for gid, prob, dy in goals:
        t = np.zeros((idx.size, 50), PREDICTION_DTYPE)
        t['id'] = scene.rows['vehicle'][idx][:, None]
        t['goal'] = gid
        t['probability'] = prob
        t['t'] = np.arange(1, 51) * 0.1
        t['x'] = xs + shift[0]
        t['y'] = ys + shift[1] + dy
        t['cov_xx'] = t['cov_yy'] = 1.0
        parts.append(t.reshape(-1))
    table = np.concatenate(parts)
    return np.sort(table, order=('id', 'goal', 't'))


def test_truth_rows_follow_the_file(i80_scene):
    s = i80_scene
    assert s.rows.size == 20200 and np.unique(s.rows['vehicle']).size == 200
    assert s.frame_no[0] == 80 and s.frame_no[-1] == 180 and len(s.frames) == 101
    assert s.change.any() and not s.change.all()
    wins = E.scene_windows(s, 'all', 10)
    # prediction times with 3 s history inside frames 80..180: 110, 120, ..., 170 (180 has no future)
    assert sorted(set(s.frame_no[wins.pos].tolist())) == list(range(110, 180, 10))
    assert len(wins) == 200 * 7
    assert wins.valid[:, -1].sum() == 200 * 3  # 110, 120, 130 reach +50 within frame 180
    # issue 11: every prediction time with 3 s history and 5 s future inside the 10 s: 110..130, 200 vehicles
    full = E.scene_windows(s, 'all', 1, full_horizon=True)
    assert len(full) == 21 * 200 and full.valid.all()


def test_score_perfect_and_shifted_predictions(i80_scene):
    s = i80_scene
    wins = E.scene_windows(s, 'all', 10)
    pos = int(wins.pos[0])
    sl = wins.at(pos)
    perfect = E.score_table(table_from_truth(s, pos), wins.vehicle[sl], wins.true[sl], wins.valid[sl])
    assert perfect.found.all()
    assert np.nanmax(perfect.ml) < 1e-4
    shifted = E.score_table(table_from_truth(s, pos, shift=(3.0, 4.0)), wins.vehicle[sl], wins.true[sl],
                            wins.valid[sl])
    assert np.allclose(shifted.ml[np.isfinite(shifted.ml)], 5.0, atol=1e-3)
    rmse, counts = P.aggregate(shifted.ml, 'rmse')
    assert np.allclose(rmse, 5.0, atol=1e-3) and (counts == 200).all()


def test_most_likely_goal_and_min_over_goals(i80_scene):
    s = i80_scene
    wins = E.scene_windows(s, 'all', 10)
    pos = int(wins.pos[0])
    sl = wins.at(pos)
    # goal 3 (lateral +2 m) is the most likely; goal 7 is exact but less likely
    table = table_from_truth(s, pos, goals=((3, 0.7, 2.0), (7, 0.3, 0.0)))
    sc = E.score_table(table, wins.vehicle[sl], wins.true[sl], wins.valid[sl])
    assert np.allclose(sc.ml[:, 0], 2.0, atol=1e-3)
    assert np.nanmax(sc.min_fde) < 1e-4 and np.nanmax(sc.min_ade) < 1e-4
    assert (sc.goals == 2).all()
    # mixture NLL: 0.3 * N(0; 0, I + floor) dominates
    expected = -np.log(0.3 / (2 * np.pi * (1 + P.COV_FLOOR)) + 0.7 / (2 * np.pi * (1 + P.COV_FLOOR))
                       * np.exp(-0.5 * 4 / (1 + P.COV_FLOOR)))
    assert np.allclose(sc.nll[:, 0], expected, atol=1e-3)


def test_windows_without_predictions_are_not_found(i80_scene):
    s = i80_scene
    wins = E.scene_windows(s, 'all', 10)
    pos = int(wins.pos[0])
    sl = wins.at(pos)
    table = table_from_truth(s, pos)
    dropped = wins.vehicle[sl][:5]
    table = table[~np.isin(table['id'], dropped)]
    sc = E.score_table(table, wins.vehicle[sl], wins.true[sl], wins.valid[sl])
    assert (~sc.found[:5]).all() and sc.found[5:].all()
    assert np.isnan(sc.ml[:5]).all()


def test_recorded_stream_scored_at_matching_stamps(i80_scene):
    s = i80_scene
    wins = E.scene_windows(s, 'all', 10)
    stream = [Predictions(stamp=s.frames[p].stamp, table=table_from_truth(s, p, shift=(0.0, 1.0)))
              for p in np.unique(wins.pos)]
    sc, timing, _ = E.score_recorded(s, wins, stream, 'test')
    assert sc.found.all() and timing.steps == 7
    assert np.allclose(sc.ml[np.isfinite(sc.ml)], 1.0, atol=1e-3)


def test_frame_numbers_reject_off_grid_and_backwards():
    assert E.frame_numbers(np.array([5.0, 5.1, 5.3]), 'x').tolist() == [0, 1, 3]
    with pytest.raises(E.EvaluationError, match='10 Hz grid'):
        E.frame_numbers(np.array([5.0, 5.15]), 'bag.mcap')
    with pytest.raises(E.EvaluationError, match='does not come after'):
        E.frame_numbers(np.array([5.0, 5.1, 5.1]), 'bag.mcap')


def test_plan_runs_protocol_covers_31_frames_per_prediction_time(i80_scene):
    wins = E.scene_windows(i80_scene, 'all', 10)
    runs = E.plan_runs(i80_scene, wins, 'protocol', isolate=False)
    assert len(runs) == 7 and all(r.steps == 31 for r in runs)
    assert [int(i80_scene.frame_no[r.stop - 1]) for r in runs] == list(range(110, 180, 10))
    stream = E.plan_runs(i80_scene, wins, 'stream', isolate=False)
    assert len(stream) == 1 and stream[0].steps == 101


def test_along_and_across_heading_split(i80_scene):
    s = i80_scene
    wins = E.scene_windows(s, 'all', 10)
    pos = int(wins.pos[0])
    sl = wins.at(pos)
    table = table_from_truth(s, pos, shift=(3.0, 4.0))
    n = sl.stop - sl.start
    sc = E.score_table(table, wins.vehicle[sl], wins.true[sl], wins.valid[sl], heading=np.zeros(n))
    assert np.allclose(sc.lon[np.isfinite(sc.lon)], 3.0, atol=1e-3)
    assert np.allclose(sc.lat[np.isfinite(sc.lat)], 4.0, atol=1e-3)
    turned = E.score_table(table, wins.vehicle[sl], wins.true[sl], wins.valid[sl], heading=np.full(n, np.pi / 2))
    assert np.allclose(turned.lon[np.isfinite(turned.lon)], 4.0, atol=1e-3)
    assert np.allclose(turned.lat[np.isfinite(turned.lat)], -3.0, atol=1e-3)
