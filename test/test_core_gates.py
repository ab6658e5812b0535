"""The plausibility gates, the fresh-track rule and the output guard (flash_ros.gates, Predictor.step).

Real I-80 traffic (../shared/ngsim) with one fault per frame between clean frames, through every input
path that reaches the core: the NGSIM reader's frames directly, and the CDR of a PointCloud2 table, a
flash_msgs/TrackedObjects and an Autoware TrackedObjects decoded as the node and the bag tools do
(`bag.decode_frame`). Every fault is rejected and counted, and every prediction of every frame equals
that of a run in which the faulty row was simply absent. The DDS side is test_node_hostile.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hostile import FAULTS, VICTIM, all_finite, assert_same_predictions, faulty, scene
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flash_ros import gates
from flash_ros.config import GateConfig, PredictorConfig
from flash_ros.frame import OBJECT_DTYPE, Frame, ObjectClass, empty_objects
from flash_ros.predictor import CV_GOAL_ID, Predictor
from flash_ros.ros import bag

MSGTYPES = {'table': 'sensor_msgs/msg/PointCloud2', 'flash': 'flash_msgs/msg/TrackedObjects',
            'autoware': 'autoware_perception_msgs/msg/TrackedObjects'}


@pytest.fixture(scope='module')
def frames(shared_ngsim):
    return scene(shared_ngsim)


@pytest.fixture(scope='module')
def i80():
    return Predictor(PredictorConfig(site='i80'))


def _twin(p: Predictor) -> Predictor:
    return Predictor(p.cfg, roadmap=p.roadmap, model=p.model)


def _rows(n: int) -> np.ndarray:
    o = empty_objects(n)
    o['id'] = np.arange(1, n + 1)
    o['x'], o['y'], o['vx'] = 100.0 + 10.0 * np.arange(n), -5.0, 15.0
    o['length'], o['width'], o['class'] = 4.5, 1.8, int(ObjectClass.CAR)
    return o


def test_admit_rejects_each_reason_once_and_keeps_the_rest():
    extent = (np.array([0.0, -50.0]), np.array([1000.0, 10.0]))
    lim = GateConfig()
    o = _rows(10)
    o['x'][0] = np.nan
    o['y'][1] = 10.0 + lim.map_margin + 1.0
    o['vx'][2] = lim.max_speed + 1.0
    o['length'][3] = 0.0
    o['width'][4] = lim.max_width + 0.5
    o['class'][5] = 7
    o['id'][6] = o['id'][7]  # the row at index 6 comes first: it is kept, index 7 is the duplicate
    o['yaw'][8] = 4.0  # wrapped, not rejected
    kept, counts = gates.admit(o, lim, extent)
    assert {k: v for k, v in counts.items() if v} == {'nonfinite': 1, 'off_extent': 1, 'speed': 1, 'size': 2,
                                                       'class': 1, 'duplicate': 1}
    assert kept['id'].tolist() == sorted(kept['id'].tolist()) and kept.size == 3
    assert kept['x'][kept['id'] == 8][0] == o['x'][6]  # the first row of the duplicated id
    assert kept['yaw'][kept['id'] == 9][0] == pytest.approx(4.0 - 2 * np.pi, abs=1e-6)
    # within the margin is admitted; the margin is a parameter
    o = _rows(1)
    o['y'] = 10.0 + lim.map_margin - 1.0
    assert gates.admit(o, lim, extent)[0].size == 1
    assert gates.admit(o, GateConfig(map_margin=10.0), extent)[1]['off_extent'] == 1


def test_admit_keeps_the_nearest_max_objects():
    extent = (np.array([0.0, -50.0]), np.array([1000.0, 10.0]))
    o = _rows(50)
    o['x'] = np.r_[np.linspace(-150.0, -10.0, 25), np.linspace(10.0, 900.0, 25)]  # 25 before the map, 25 on it
    kept, counts = gates.admit(o, GateConfig(max_objects=30), extent)
    assert kept.size == 30 and counts['over_capacity'] == 20
    assert set(kept['id'].tolist()) == set(range(21, 51))  # the 25 on the map and the 5 closest before it


def test_implausible_motion_jump_and_accel():
    lim = GateConfig()
    ht = np.array([[np.nan, 0.0, 0.1]] * 3)
    hx = np.array([[np.nan, 0.0, 1.0]] * 3)
    hy = np.zeros((3, 3))
    x = np.array([2.0, 1.0 + lim.max_speed * 0.1 + lim.jump_margin + 0.1, 3.0])
    jump, accel = gates.implausible_motion(ht, hx, hy, 0.2, x, np.zeros(3), lim, np.array([1.0, 1.0, 40.0]))
    assert jump.tolist() == [False, True, False] and accel.tolist() == [False, False, True]


@pytest.mark.parametrize('fmt', ['reader', 'table', 'flash', pytest.param('autoware', marks=pytest.mark.ros)])
def test_each_fault_costs_its_row_and_nothing_else(frames, i80, fmt):
    """One fault per frame, clean frames between: rejected and counted, and every frame's predictions equal
    those of a run in which the faulty row was absent (positions within 1e-9 m)."""
    hit, absent, where = faulty(frames, fmt)
    assert len(where) == sum(fmt in f.formats for f in FAULTS)
    bag.register_types()
    run, ref = _twin(i80), _twin(i80)
    for k, (f_hit, f_abs) in enumerate(zip(hit, absent, strict=True)):
        stats = {}
        if fmt != 'reader':
            f_hit = bag.decode_frame(bag.encode_frame(f_hit, fmt), MSGTYPES[fmt], stats=stats)
            f_abs = bag.decode_frame(bag.encode_frame(f_abs, fmt), MSGTYPES[fmt])
        got, want = run.step(f_hit), ref.step(f_abs)
        fault = where.get(k)
        what = f'{fmt}, frame {k} ({fault.name if fault else "clean"})'
        rejected = stats.get('rejected', 0) + sum(run.last_gates[r] for r in gates.REASONS)
        fresh = run.last_gates['fresh_jump'] + run.last_gates['fresh_accel']
        assert (rejected, fresh) == ((1, 0) if fault else (0, 0)), what
        if fault and fault.reason != 'nonfinite' and fault.reason != 'duplicate' or fmt == 'reader' and fault:
            assert run.last_gates[fault.reason] == 1, what  # the gates, not the decoder, caught it
        assert_same_predictions(got.table, want.table, what)
        assert all_finite(got.table), what
        if not fault:  # a clean frame is answered in full
            assert np.array_equal(np.unique(got.table['id']), np.unique(f_hit.objects['id'])), what


def test_impossible_jump_starts_a_fresh_track(frames, i80):
    """A row 200 m from its vehicle's last position (on the map) is a new track, never fitted into the old one:
    the run equals one in which that row and the vehicle's later rows carry a new id."""
    victim = int(frames[0].objects['id'][VICTIM])
    new_id = victim + 100000
    run, ref = _twin(i80), _twin(i80)
    k_jump = 6
    for k, f in enumerate(frames[:12]):
        objs = f.objects.copy()
        if k == k_jump:
            objs['x'][VICTIM] += 200.0
        renamed = objs.copy()
        if k >= k_jump:
            renamed['id'][VICTIM] = new_id
        got, want = run.step(Frame(f.stamp, objs)), ref.step(Frame(f.stamp, renamed))
        # back to its real position next frame: another impossible jump, another fresh track
        assert run.last_gates['fresh_jump'] == (1 if k in (k_jump, k_jump + 1) else 0), k
        assert ref.last_gates['fresh_jump'] == (1 if k == k_jump + 1 else 0), k
        want_t = want.table.copy()
        want_t['id'][want_t['id'] == new_id] = victim
        want_t = want_t[np.lexsort((want_t['t'], want_t['goal'], want_t['id']))]
        assert_same_predictions(got.table, want_t, f'frame {k}')
    assert np.isfinite(run.last_agents.accel).all()


def test_fault_injected_non_finite_profile_gives_the_cv_fallback_flagged(frames, i80, monkeypatch):
    """A NaN forced into the profile model's output for every goal of one agent, inside a real Predictor:
    its modes are dropped, it gets the CV fallback (a single CV mode: off_map in the typed output), nothing
    non-finite comes out, and every other agent keeps its modes."""
    from flash_ros.map import goals as goals_mod
    from flash_ros.ros import typed

    p = _twin(i80)
    victim = int(frames[0].objects['id'][VICTIM])
    real_extract, real_predict = goals_mod.extract_goals, p.model.predict
    pair_agent = [None]  # agent id of every goal row of the step, in the order the model sees them

    def spy(roadmap, agents, *args, **kwargs):
        gs = real_extract(roadmap, agents, *args, **kwargs)
        pair_agent[0] = agents.id[np.asarray(gs.agent)]
        return gs

    class Faulty:
        baselines = p.model.baselines

        def predict(self, inputs):
            mean, var = real_predict(inputs)
            mean = np.where((pair_agent[0] == victim)[:, None], np.nan, mean)
            return mean, var

    monkeypatch.setattr(goals_mod, 'extract_goals', spy)
    p.model = Faulty()
    for k, f in enumerate(frames[:6]):
        out = p.step(f)
        assert all_finite(out.table), k
        rows = out.table[out.table['id'] == victim]
        assert rows.size and (rows['goal'] == CV_GOAL_ID).all() and (rows['probability'] == 1.0).all(), k
        assert p.last_dropped == int((pair_agent[0] == victim).sum()) > 0, k
        others = out.table[out.table['id'] != victim]
        assert np.unique(others['id']).size == f.objects.size - 1 and (others['goal'] != CV_GOAL_ID).any(), k
        raw = typed.encode_predicted_agents(out, p.last_agents, p.last_objects, header_stamp=(1, 0), steps=50,
                                            output_dt=0.1)
        assert all_finite(typed.decode_predicted_agents(raw).table), k


def test_fault_injected_non_finite_posterior_is_guarded(frames, i80, monkeypatch):
    """A NaN forced into the posterior of every pair of one agent (inference.update inside the real step): the
    output guard drops those modes, counts them, and gives the agent the CV fallback (`last_guarded`)."""
    from flash_ros.motion import inference

    p = _twin(i80)
    victim = int(frames[0].objects['id'][VICTIM])
    real_update = inference.update
    frame_ids = [None]  # the agents of the step by id: one pair segment each, in this order

    def nan_update(prior, loglik, has_lik, starts, counts, cfg, **kw):
        post = real_update(prior, loglik, has_lik, starts, counts, cfg, **kw)
        return np.where(np.repeat(frame_ids[0], counts) == victim, np.nan, post)

    monkeypatch.setattr(inference, 'update', nan_update)
    for k, f in enumerate(frames[:4]):
        frame_ids[0] = np.sort(f.objects['id'])
        out = p.step(f)
        assert all_finite(out.table), k
        rows = out.table[out.table['id'] == victim]
        assert rows.size and (rows['goal'] == CV_GOAL_ID).all() and (rows['probability'] == 1.0).all(), k
        assert p.last_guarded == 1 and p.last_dropped >= 1, k
        assert np.unique(out.table['id']).size == f.objects.size
        assert all(np.isfinite(v) for v in p.posterior(victim).values())


def test_max_objects_bounds_a_huge_frame(frames, i80):
    p = _twin(i80)
    f = frames[5]
    copies = 5000 // f.objects.size + 1
    big = np.tile(f.objects, copies)[:5000]
    big['id'] = np.arange(1, 5001, dtype=np.uint32)
    out = p.step(Frame(f.stamp, big))
    assert p.last_gates['over_capacity'] == 5000 - p.cfg.gates.max_objects
    assert np.unique(out.table['id']).size == p.cfg.gates.max_objects


HOSTILE = st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e39, 0.0, -4.5, 1e6, 3.0e38])


@st.composite
def hostile_frames(draw):
    """A whole frame of rows on and around the I-80 map with hostile values in any field."""
    n = draw(st.integers(0, 25))
    o = empty_objects(n)
    o['id'] = draw(st.lists(st.integers(0, 40), min_size=n, max_size=n))
    o['x'] = draw(st.lists(st.floats(-300, 1100), min_size=n, max_size=n))
    o['y'] = draw(st.lists(st.floats(-60, 20), min_size=n, max_size=n))
    o['vx'] = draw(st.lists(st.floats(-5, 40), min_size=n, max_size=n))
    o['yaw'] = draw(st.lists(st.floats(-10, 10), min_size=n, max_size=n))
    o['length'], o['width'], o['class'] = 4.5, 1.8, 2
    with np.errstate(over='ignore'):  # 1e39 and 1e308 become inf in float32 fields: wanted
        for _ in range(draw(st.integers(0, 6))):
            if n:
                name = draw(st.sampled_from(['x', 'y', 'z', 'yaw', 'vx', 'vy', 'length', 'width']))
                o[name][draw(st.integers(0, n - 1))] = draw(HOSTILE)
    if n and draw(st.booleans()):
        o['class'][draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
    return o, draw(st.floats(0.05, 0.3))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seq=st.lists(hostile_frames(), min_size=1, max_size=4))
def test_hostile_frames_never_give_non_finite_output(i80, seq):
    p = i80
    p.reset()
    t = 100.0
    for objs, dt in seq:
        t += dt
        out = p.step(Frame(t, objs))
        assert all_finite(out.table)
        kept = p.last_objects
        assert sum(p.last_gates[r] for r in gates.REASONS) == objs.size - kept.size
        assert np.isin(out.table['id'], kept['id']).all()
        assert np.unique(out.table['id']).size == kept.size  # every admitted row is answered
        for name in ('x', 'y', 'speed', 'accel', 'yaw'):
            assert np.isfinite(getattr(p.last_agents, name)).all(), name
        assert kept.dtype == OBJECT_DTYPE
