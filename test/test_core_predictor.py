"""Predictor: interface contract, state rules, baselines, determinism, real replica frames."""

import itertools

import numpy as np
import pytest

from flash_ros.config import PredictorConfig
from flash_ros.data.ngsim import frames, read_ngsim
from flash_ros.frame import PREDICTION_DTYPE, Frame, empty_objects
from flash_ros.predictor import CV_GOAL_ID, Predictor, PredictorError

SAMPLE = 'replica/sample-us101-0750am-0752am.txt.gz'


@pytest.fixture(scope='module')
def us101_rows(shared_ngsim):
    return read_ngsim(shared_ngsim / SAMPLE, site='us101').rows


@pytest.fixture(scope='module')
def flash():
    return Predictor(PredictorConfig(site='us101'))


def objects(ids, x, y, vx, vy=0.0, length=4.5):
    o = empty_objects(len(ids))
    o['id'] = ids
    o['x'], o['y'], o['vx'], o['vy'] = x, y, vx, vy
    o['yaw'] = np.arctan2(o['vy'], o['vx'])
    o['length'], o['width'], o['class'] = length, 1.8, 2
    return o


def check_contract(pred, cfg):
    tab = pred.table
    assert tab.dtype == PREDICTION_DTYPE
    k = int(round(cfg.trajectory.horizon / cfg.output_dt))
    assert tab.size % k == 0
    order = np.lexsort((tab['t'], tab['goal'], tab['id']))
    assert (order == np.arange(tab.size)).all(), 'rows must be ordered by (id, goal, t)'
    np.testing.assert_allclose(tab['t'][:k], cfg.output_dt * np.arange(1, k + 1), atol=1e-6)
    first = tab[tab['t'] == tab['t'][0]]
    ids, start = np.unique(first['id'], return_index=True)
    sums = np.add.reduceat(first['probability'].astype(np.float64), start)
    np.testing.assert_allclose(sums, 1.0, atol=1e-5)
    assert set(pred.timings_ms) >= {'data', 'profiles', 'inference', 'total'}
    assert np.isfinite(tab['x']).all() and np.isfinite(tab['cov_xx']).all()


def test_empty_frames_and_off_map_agents(flash):
    flash.reset()
    out = flash.step(Frame(0.0, empty_objects(0)))
    assert out.table.size == 0
    # off the map's lanes but within the gates' margin of its extent: the CV fallback, probability 1
    x0, y0 = flash.roadmap.bounds[1] + 0.5 * flash.cfg.gates.map_margin
    out = flash.step(Frame(0.1, objects([7], x0, y0, 10.0)))
    check_contract(out, flash.cfg)
    assert flash.last_fallback == 1
    assert (out.table['goal'] == CV_GOAL_ID).all() and (out.table['probability'] == 1.0).all()
    np.testing.assert_allclose(out.table['x'][-1], x0 + 50.0, rtol=1e-6)
    # far beyond it (100 km): rejected at the door and counted, not predicted
    out = flash.step(Frame(0.2, objects([7, 8], [x0 + 0.1, 1e5], [y0, 1e5], 10.0)))
    assert set(out.table['id'].tolist()) == {7} and flash.last_gates['off_extent'] == 1


def test_on_map_agent_gets_goals_and_bad_rows_are_dropped(flash):
    flash.reset()
    o = objects([3, 3, 9], [50.0, 60.0, np.nan], [-5.5, -5.5, 0.0], [15.0, 15.0, 15.0])
    out = flash.step(Frame(1.0, o))
    check_contract(out, flash.cfg)
    assert set(out.table['id'].tolist()) == {3}  # the duplicate id and the NaN row are gone
    assert len(np.unique(out.table['goal'])) >= 2
    assert flash.last_fallback == 0


@pytest.mark.parametrize('method', ['cv', 'da'])
def test_baselines_have_one_goal_and_cv_is_constant_velocity(method):
    p = Predictor(PredictorConfig(method=method))
    out = p.step(Frame(5.0, objects([1, 2], [0.0, 10.0], [0.0, 3.0], [10.0, 20.0])))
    check_contract(out, p.cfg)
    assert (out.table['goal'] == CV_GOAL_ID).all() and (out.table['probability'] == 1.0).all()
    if method == 'cv':
        row = out.table[(out.table['id'] == 2) & np.isclose(out.table['t'], 3.0)][0]
        assert row['x'] == pytest.approx(70.0, abs=1e-3) and row['y'] == pytest.approx(3.0, abs=1e-4)


def test_time_backwards_and_long_gaps_reset(flash):
    flash.reset()
    o = objects([1], 50.0, -5.5, 15.0)
    flash.step(Frame(10.0, o))
    flash.step(Frame(10.1, o))
    assert flash.n_agents == 1 and flash.last_reset == ''
    flash.step(Frame(9.0, o))
    assert 'backwards' in flash.last_reset
    flash.step(Frame(9.0 + flash.cfg.max_gap + 0.5, o))
    assert 'gap' in flash.last_reset


def test_unseen_agents_are_dropped_after_drop_after(flash):
    flash.reset()
    flash.step(Frame(0.0, objects([1, 2], [50.0, 80.0], [-5.5, -5.5], [15.0, 15.0])))
    flash.step(Frame(0.5, objects([1], 57.5, -5.5, 15.0)))
    assert flash.n_agents == 2 and flash.posterior(2)
    flash.step(Frame(0.5 + flash.cfg.drop_after + 0.05, objects([1], 73.0, -5.5, 15.0)))
    assert flash.n_agents == 1 and not flash.posterior(2)


def test_irregular_steps_and_repeated_stamps_do_not_crash(us101_rows):
    p = Predictor(PredictorConfig(site='us101'))
    stamps = []
    for i, fr in enumerate(itertools.islice(frames(us101_rows), 60)):
        if i % 7 == 3:
            continue  # dropped frames
        fr.stamp += 0.013 * (i % 3)  # jitter
        out = p.step(fr)
        stamps.append(fr.stamp)
        check_contract(out, p.cfg)
        if i == 20:
            again = p.step(fr)  # the same frame twice: no new evidence
            check_contract(again, p.cfg)
    assert p.n_agents > 50


def test_same_frames_give_bit_identical_tables(us101_rows):
    fr = list(itertools.islice(frames(us101_rows), 25))
    a, b = Predictor(PredictorConfig(site='us101')), Predictor(PredictorConfig(site='us101'))
    for f in fr:
        ta, tb = a.step(f).table, b.step(f).table
    assert ta.tobytes() == tb.tobytes()
    a.reset()
    for f in fr:
        tc = a.step(f).table
    assert tc.tobytes() == tb.tobytes()


def test_predict_then_commit_is_step(us101_rows):
    """The node's split (predict, publish, commit) predicts what step does, frame by frame; a commit left out is
    made by the next predict, and posterior() reads the committed state."""
    fr = list(itertools.islice(frames(us101_rows), 25))
    a, b, c = (Predictor(PredictorConfig(site='us101')) for _ in range(3))
    for i, f in enumerate(fr):
        ta = a.step(f).table
        tb = b.predict(f).table
        assert b._pending is not None
        b.commit()
        assert b._pending is None
        tc = c.predict(f).table  # never committed explicitly
        assert ta.tobytes() == tb.tobytes() == tc.tobytes(), f'frame {i}'
    agent = int(fr[-1].objects['id'][0])
    assert a.posterior(agent) == b.posterior(agent) == c.posterior(agent) and len(a.posterior(agent)) > 1
    c.reset()  # a pending commit is dropped with the state
    assert c._pending is None and c.n_agents == 0


def test_bad_config_is_rejected():
    cfg = PredictorConfig(method='cv')
    cfg.output_dt = 0.05
    with pytest.raises(PredictorError, match='output_dt'):
        Predictor(cfg)


def test_output_dt_off_the_trajectory_grid_is_interpolated():
    cfg = PredictorConfig(method='cv')
    cfg.output_dt = 0.25
    p = Predictor(cfg)
    out = p.step(Frame(0.0, objects([4], 0.0, 0.0, 12.0)))
    check_contract(out, cfg)
    assert out.table.size == 20
    np.testing.assert_allclose(out.table['x'], 12.0 * 0.25 * np.arange(1, 21), rtol=1e-5)


def test_first_observation_is_weighed_by_the_bias_not_a_tie(flash):
    """Paper, Figure 5: the bias of the plans made at the first observation orders the goals at once, so a new
    agent driving straight in its lane is most likely following it (a uniform first posterior made the first goal
    in id order, CHANGE_LEFT, the most likely goal of every new agent)."""
    from flash_ros.frame import GoalType
    for y in (-5.5, -9.0, -12.5):
        flash.reset()
        out = flash.step(Frame(1.0, objects([3], 50.0, y, 15.0)))
        first = out.table[out.table['t'] == out.table['t'][0]]
        types = set(first['goal_type'].tolist())
        assert {GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT} <= types
        best = first['goal_type'][np.argmax(first['probability'])]
        assert best in (GoalType.FOLLOW_LANE, GoalType.FOLLOW_OFFSET)
        assert np.ptp(first['probability']) > 0.05


class _NanFirstGoal:
    """The bundled experts, with a NaN motion profile for the first goal row of every frame."""

    def __init__(self, model):
        self.model, self.baselines = model, model.baselines

    def predict(self, inputs):
        mean, var = self.model.predict(inputs)
        mean = mean.copy()
        mean[0] = np.nan
        return mean, var


def test_non_finite_trajectory_is_dropped_per_pair_and_counted(flash):
    bad = Predictor(PredictorConfig(site='us101'), roadmap=flash.roadmap, model=_NanFirstGoal(flash.model))
    flash.reset()
    for k in range(8):
        o = objects([3], 50.0 + 1.5 * k, -5.5, 15.0)
        ref, out = flash.step(Frame(0.1 * k, o)), bad.step(Frame(0.1 * k, o))
        check_contract(out, bad.cfg)
        assert bad.last_dropped == 1 and flash.last_dropped == 0
        n_ref = len(np.unique(ref.table['goal']))
        goals = np.unique(out.table['goal'])
        assert len(goals) == n_ref - 1  # only the NaN pair is gone; the agent keeps its other goals
        post = bad.posterior(3)
        assert set(post) == set(goals.tolist()) and all(np.isfinite(list(post.values())))
        assert sum(post.values()) == pytest.approx(1.0)
