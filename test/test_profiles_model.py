"""The MDN experts: NLL, training, normalisation round-trip, load errors, CV/DA baselines."""

import json
import math

import numpy as np
import pytest

from flash_ros.profiles.experts import (
    BUNDLED_DIR,
    Baselines,
    ModelError,
    ProfileModel,
    cv_profile,
    da_mean,
    da_profile,
    gaussian_nll,
)
from flash_ros.profiles.layout import (
    EXPERTS,
    HORIZONS,
    N_EGO,
    N_EXPERTS,
    N_FEATURES,
    TREND_COLUMNS,
    TREND_START,
    ProfileInputs,
    card_columns,
)

try:  # training needs torch; the Noble run (`make test-noble`: --without torch) has none and skips the tests marked so
    import torch

    from flash_ros.learning.training import MDN, TrainSettings, expert_mask, fit_baselines, fit_expert, mdn_nll, widen
except ModuleNotFoundError as exc:
    if exc.name != 'torch':
        raise


def _synthetic(n, seed=0):
    """Distances of a vehicle holding its acceleration for 2 s, plus noise growing with the horizon."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, N_FEATURES), np.float32)
    x[:, 0] = rng.uniform(2, 30, n)
    x[:, 1] = rng.normal(0, 1.0, n)
    x[:, 2] = rng.choice([1, 2, 3], n)
    t_acc = np.minimum(HORIZONS, 2.0)
    dist = x[:, :1] * HORIZONS + 0.5 * x[:, 1:2] * t_acc ** 2 + x[:, 1:2] * t_acc * (HORIZONS - t_acc)
    dist = dist + rng.normal(0, 0.3, (n, 5)) * HORIZONS
    return x, np.maximum(dist, 0.0)


@pytest.mark.torch
def test_mdn_nll_is_the_diagonal_gaussian_nll():
    rng = np.random.default_rng(1)
    out = torch.tensor(rng.normal(size=(7, 10)), dtype=torch.float64)
    y = torch.tensor(rng.normal(size=(7, 5)), dtype=torch.float64)
    mu, sd = out[:, :5].numpy(), np.exp(out[:, 5:].numpy())
    want = np.mean([sum(-math.log(1 / (sd[i, k] * math.sqrt(2 * math.pi))
                                  * math.exp(-0.5 * ((y[i, k].item() - mu[i, k]) / sd[i, k]) ** 2))
                        for k in range(5)) for i in range(7)])
    assert float(mdn_nll(out, y)) == pytest.approx(want, rel=1e-9)
    assert gaussian_nll(y.numpy(), mu, sd ** 2).sum(axis=1).mean() == pytest.approx(want, rel=1e-9)
    # the NLL is lowest at the true mean, and a too-narrow sd is penalised
    wide = out.clone()
    wide[:, :5] = y
    assert float(mdn_nll(wide, y)) < float(mdn_nll(out, y))


@pytest.mark.torch
def test_training_beats_constant_velocity_on_held_out_data():
    x, d = _synthetic(6000)
    xv, dv = _synthetic(2000, seed=9)
    e = fit_expert(0, x, d, xv, dv, TrainSettings(batch=256, epochs=8, seed=0))
    mean, var = e.predict(xv.astype(np.float64))
    cv = xv[:, :1] * HORIZONS
    rmse = np.sqrt(((mean - dv) ** 2).mean(axis=0))
    rmse_cv = np.sqrt(((cv - dv) ** 2).mean(axis=0))
    assert rmse[-1] < 0.5 * rmse_cv[-1]
    assert gaussian_nll(dv, mean, var).sum(1).mean() == pytest.approx(e.card['val_nll'], abs=0.05)
    assert e.card['train_samples'] == 6000 and e.card['epochs'] == 8 and len(e.card['nll_per_epoch']) == 8


@pytest.mark.torch
def test_distance_target_ablation_learns_the_distances_themselves(tmp_path):
    """`train --target distance`: the network's output is the distance, not the residual over CV (the card says so,
    and the numpy decoder adds no CV term, also after a save and load)."""
    x, d = _synthetic(6000)
    xv, dv = _synthetic(2000, seed=9)
    e = fit_expert(0, x, d, xv, dv, TrainSettings(batch=256, epochs=8, seed=0, residual=False))
    assert e.card['residual_over_cv'] is False
    np.testing.assert_allclose(e.y_mean, d.mean(axis=0), rtol=1e-5)  # normalised on the distances
    mean, _ = e.predict(xv.astype(np.float64))
    assert np.sqrt(((mean - dv) ** 2).mean(axis=0))[-1] < np.sqrt(((xv[:, :1] * HORIZONS - dv) ** 2).mean(axis=0))[-1]
    r = fit_expert(0, x, d, xv, dv, TrainSettings(batch=256, epochs=8, seed=0))
    assert r.card['residual_over_cv'] is True and not np.allclose(r.y_mean, e.y_mean)
    # the same raw network output decodes with, resp. without, the CV term
    head = e.raw_head(xv[:5].astype(np.float64))
    np.testing.assert_allclose(mean[:5], np.maximum.accumulate(np.clip(e.y_mean + e.y_std * head[:, :5], 0, None),
                                                               axis=1), rtol=1e-6, atol=0.5)


@pytest.mark.torch
def test_numpy_inference_matches_torch_and_survives_save_load(tmp_path):
    x, d = _synthetic(3000)
    experts = [fit_expert(i, x, d, x[:200], d[:200], TrainSettings(batch=512, epochs=1, seed=i)) for i in range(4)]
    experts += [widen(experts[0], i, 0) for i in range(4, N_EXPERTS)]
    b = fit_baselines(x[:, 0], x[:, 1], d)
    model = ProfileModel(experts, b)
    model.save(tmp_path)
    loaded = ProfileModel.load(tmp_path)
    rng = np.random.default_rng(5)
    xs, _ = _synthetic(300, seed=5)
    xs[:, 3:] = rng.normal(size=(300, N_FEATURES - 3))
    expert = rng.integers(0, N_EXPERTS, 300)
    inputs = ProfileInputs(xs, expert, expert >= 4, np.zeros(300, int), np.zeros(300, int))
    mean, var = loaded.predict(inputs)
    # reference: torch network on explicitly normalised inputs, then de-normalised residual over CV
    for i in (0, 2, 3, 7):
        e = loaded.experts[i]
        cols = card_columns(i, e.card)
        net = MDN(len(cols)).double()
        lin = [m for m in net.net if isinstance(m, torch.nn.Linear)]
        for layer, w, bias in zip(lin, e.weights, e.biases, strict=True):
            layer.weight.data = torch.tensor(w.T, dtype=torch.float64)
            layer.bias.data = torch.tensor(bias, dtype=torch.float64)
        rows = expert == i
        z = (xs[rows][:, cols].astype(np.float64) - e.x_mean) / e.x_std
        out = net(torch.tensor(z)).detach().numpy()
        np.testing.assert_allclose(e.raw_head(xs[rows].astype(np.float64)), out, rtol=1e-5, atol=1e-5)
        ref = xs[rows, :1] * HORIZONS + e.y_mean + e.y_std * out[:, :5]
        np.testing.assert_allclose(var[rows], (e.y_std * np.exp(np.clip(out[:, 5:], -7, 7))) ** 2, rtol=1e-5,
                                   err_msg=f'expert {i}')
        # the mean is the de-normalised residual over CV wherever it is physical (inside the envelope, monotone)
        v = xs[rows, :1].astype(np.float64)
        t_stop = np.minimum(HORIZONS, v / 9.0)
        lo = v * t_stop - 4.5 * t_stop ** 2  # braking at 9 m/s^2 to a stop
        monotone = np.diff(ref, axis=1, prepend=0) >= 0
        inside = np.all((ref <= v * HORIZONS + 2.0 * HORIZONS ** 2) & (ref >= lo) & monotone, axis=1)
        np.testing.assert_allclose(mean[rows][inside], ref[inside], rtol=1e-5, atol=1e-4)
        assert np.all(mean[rows] <= v * HORIZONS + 2.0 * HORIZONS ** 2 + 1e-9)
    # an expert widened from expert 0 ignores its extra columns: same answer as expert 0
    inputs0 = ProfileInputs(xs, np.zeros(300, int), np.zeros(300, bool), np.zeros(300, int), np.zeros(300, int))
    inputs19 = ProfileInputs(xs, np.full(300, 19), np.ones(300, bool), np.full(300, 3), np.full(300, 3))
    np.testing.assert_allclose(loaded.predict(inputs0)[0], loaded.predict(inputs19)[0], rtol=1e-9)
    np.testing.assert_allclose(loaded.baselines.cv_var, b.cv_var)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(ModelError, match='model folder not found'):
        ProfileModel.load(tmp_path / 'nope')
    model = ProfileModel.load(BUNDLED_DIR)
    model.save(tmp_path)
    (tmp_path / 'expert_07.npz').unlink()
    with pytest.raises(ModelError, match=r'expert_07\.npz.*not found'):
        ProfileModel.load(tmp_path)
    (tmp_path / 'expert_07.npz').write_bytes(b'not a zip file')
    with pytest.raises(ModelError, match=r'expert_07\.npz: cannot read'):
        ProfileModel.load(tmp_path)
    e = model.experts[7].arrays()
    e['w1'] = e['w1'][:, :5]
    np.savez(tmp_path / 'expert_07.npz', **e)
    with pytest.raises(ModelError, match=r'expert_07\.npz: expert 7: layer sizes do not chain'):
        ProfileModel.load(tmp_path)
    model.save(tmp_path)
    (tmp_path / 'expert_11.json').write_text('{broken')
    with pytest.raises(ModelError, match=r'expert_11\.json'):
        ProfileModel.load(tmp_path)
    model.save(tmp_path)
    (tmp_path / 'baselines.json').write_text(json.dumps({'cv_var': [1, 2, 3], 'da_var': [1] * 5, 'da_tau': 1}))
    with pytest.raises(ModelError, match=r'baselines\.json'):
        ProfileModel.load(tmp_path)


def test_bundled_model_predicts_sane_profiles():
    model = ProfileModel.load()
    n = 400
    rng = np.random.default_rng(2)
    x = np.zeros((n, N_FEATURES), np.float32)
    x[:, 0] = rng.uniform(0, 30, n)
    x[:, 2] = 2
    x[:, 3:N_EGO] = 0.0  # steady: no speed gain over the last 0.5 / 1 / 2 s
    expert = rng.integers(0, N_EXPERTS, n)
    mean, var = model.predict(ProfileInputs(x, expert, expert >= 4, np.zeros(n, int), np.zeros(n, int)))
    assert mean.shape == var.shape == (n, 5)
    assert np.all(np.isfinite(mean)) and np.all(var > 0)
    assert np.all(np.diff(mean, axis=1) >= 0) and np.all(mean >= 0)
    # a faster vehicle travels further (same expert, no neighbours)
    fast = ProfileInputs(x[:2].copy(), np.zeros(2, int), np.zeros(2, bool), np.zeros(2, int), np.zeros(2, int))
    fast.x[0, 0], fast.x[1, 0] = 5.0, 25.0
    m2, _ = model.predict(fast)
    assert m2[1, -1] > m2[0, -1] + 50


@pytest.mark.torch
def test_cv_and_da_profiles():
    b = Baselines(np.arange(1.0, 6.0), np.arange(2.0, 7.0), 2.0)
    speed = np.array([10.0, 0.0, 20.0])
    accel = np.array([0.0, 1.0, -12.0])
    m, v = cv_profile(speed, b)
    np.testing.assert_allclose(m, speed[:, None] * HORIZONS)
    np.testing.assert_allclose(v, np.broadcast_to(b.cv_var, (3, 5)))
    m, v = da_profile(speed, accel, b)
    np.testing.assert_allclose(m[0], 10 * HORIZONS)  # no acceleration: CV
    tau = 2.0
    want = 0.0 + 1.0 * tau * (HORIZONS - tau * (1 - np.exp(-HORIZONS / tau)))
    np.testing.assert_allclose(m[1], want)
    # hard braking: the speed reaches 0 and the vehicle then stays put
    t_stop = -tau * math.log(1 - 20.0 / (12.0 * tau))
    d_stop = 20 * t_stop - 12 * tau * (t_stop - tau * (1 - math.exp(-t_stop / tau)))
    assert m[2, -1] == pytest.approx(d_stop) and np.all(np.diff(m[2]) >= 0)
    # the fit recovers the decay time that generated the data and the variances of the errors
    rng = np.random.default_rng(0)
    s, a = rng.uniform(5, 25, 5000), rng.normal(0, 1, 5000)
    d = da_mean(s, a, 3.0) + rng.normal(0, 0.5, (5000, 5))
    fb = fit_baselines(s, a, d)
    assert fb.da_tau == 3.0
    np.testing.assert_allclose(fb.da_var, 0.25, rtol=0.1)
    assert np.all(fb.cv_var > fb.da_var)


@pytest.mark.torch
def test_expert_masks_augment_with_more_agents():
    change = np.array([0, 0, 0, 1, 1, 1], bool)
    nf = np.array([0, 2, 3, 0, 1, 3])
    ns = np.array([0, 0, 0, 2, 3, 1])
    by = {s.name: expert_mask(s, change, nf, ns) for s in EXPERTS}
    np.testing.assert_array_equal(by['follow_f0'], [1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(by['follow_f2'], [0, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(by['change_f0_s0'], [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(by['change_f1_s2'], [0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(by['change_f3_s1'], [0, 0, 0, 0, 0, 1])


@pytest.mark.torch
def test_search_picks_each_experts_best_trial_and_writes_it_into_the_card():
    from flash_ros.learning.training import sample_settings, select_per_expert, train_collection
    rng = np.random.default_rng(5)
    n = 4000
    x, d = _synthetic(n, 0)
    change = rng.random(n) < 0.4
    n_front = rng.integers(0, 4, n)
    n_side = np.where(change, rng.integers(0, 4, n), 0)
    xv, dv = _synthetic(1500, 1)
    cv_ = rng.random(1500) < 0.4
    fv, sv = rng.integers(0, 4, 1500), np.where(cv_, rng.integers(0, 4, 1500), 0)
    draws = np.random.default_rng(0)
    trials = []
    for k in range(2):
        if k == 0:
            follow, chg = TrainSettings(512, 1, 1e-3, 0), TrainSettings(256, 1, 1e-3, 0)
        else:  # a draw from the search space, cut to 1 epoch and large batches to keep the test short
            f, c = sample_settings(draws, 0)
            follow = TrainSettings(1024, 1, f.lr, 0, hidden=f.hidden, components=f.components)
            chg = TrainSettings(512, 1, c.lr, 0, hidden=c.hidden, components=c.components)
        experts = train_collection(x, d, change, n_front, n_side, xv, dv, cv_, fv, sv, follow, chg, jobs=1,
                                   min_samples=50)
        trials.append({'trial': k, 'seed': 0, 'follow': follow, 'change': chg, 'experts': experts, 'seconds': 0.0})
    chosen = select_per_expert(trials)
    assert len(chosen) == len(EXPERTS)
    for i, e in enumerate(chosen):
        s = e.card['search']
        assert s['trials'] == 2 and len(s['candidates']) == 2
        nll = [c['val_nll'] for c in s['candidates']]
        assert s['chosen_trial'] == int(np.argmin(nll))
        assert e is trials[s['chosen_trial']]['experts'][i]
        st = trials[1]['follow' if not EXPERTS[i].change else 'change']
        assert s['candidates'][1]['lr'] == st.lr
        assert s['candidates'][1]['hidden'] == list(st.hidden) and s['candidates'][1]['components'] == st.components
        assert s['candidates'][0]['hidden'] == [64, 32] and s['candidates'][0]['components'] == 1
        assert e.hidden == tuple(s['candidates'][s['chosen_trial']]['hidden'])
    # the draw differs from the defaults
    assert trials[1]['follow'].lr != trials[0]['follow'].lr


@pytest.mark.torch
def test_the_search_draws_widths_depths_and_components():
    from flash_ros.learning.training import (
        SEARCH_CHANGE_BATCH,
        SEARCH_CHANGE_EPOCHS,
        SEARCH_COMPONENTS,
        SEARCH_DEPTHS,
        SEARCH_FOLLOW_BATCH,
        SEARCH_FOLLOW_EPOCHS,
        SEARCH_LR,
        SEARCH_WIDTHS,
        sample_settings,
    )
    rng = np.random.default_rng(0)
    draws = [sample_settings(rng, 3) for _ in range(200)]
    for f, c in draws:
        assert f.lr == c.lr and SEARCH_LR[0] <= f.lr <= SEARCH_LR[1] and f.seed == c.seed == 3
        assert f.batch in SEARCH_FOLLOW_BATCH and f.epochs in SEARCH_FOLLOW_EPOCHS
        assert c.batch in SEARCH_CHANGE_BATCH and c.epochs in SEARCH_CHANGE_EPOCHS
        for st in (f, c):
            assert len(st.hidden) in SEARCH_DEPTHS and set(st.hidden) <= set(SEARCH_WIDTHS)
            assert st.components in SEARCH_COMPONENTS
    every = [st for pair in draws for st in pair]
    assert {len(st.hidden) for st in every} == set(SEARCH_DEPTHS)
    assert {w for st in every for w in st.hidden} == set(SEARCH_WIDTHS)
    assert {st.components for st in every} == set(SEARCH_COMPONENTS)
    assert any(f.hidden != c.hidden for f, c in draws)  # drawn per family
    with pytest.raises(ValueError, match=r'TrainSettings.hidden: 1..3 positive integer widths, got \(64, 64, 64, 64\)'):
        TrainSettings(256, 1, hidden=(64, 64, 64, 64))
    with pytest.raises(ValueError, match='TrainSettings.components: 1..3, got 0'):
        TrainSettings(256, 1, components=0)


@pytest.mark.torch
def test_the_context_free_expert_reads_no_speed_level():
    """follow_f0 sees the speed gains and the acceleration, not the speed: its residual over CV is the same at any
    speed level; the experts with a vehicle in view still read the speed."""
    assert 0 not in EXPERTS[0].columns and EXPERTS[0].context_free
    assert all(0 in EXPERTS[i].columns for i in range(1, N_EXPERTS))
    x, d = _synthetic(3000)
    e = fit_expert(0, x, d, x[:300], d[:300], TrainSettings(batch=512, epochs=2, seed=0))
    assert e.card['input_names'] == ['ego.accel', 'ego.cls', 'ego.speed_gain_0.5s', 'ego.speed_gain_1s',
                                     'ego.speed_gain_2s']
    q = np.zeros((2, N_FEATURES))
    q[:, 0], q[:, 1], q[:, 2] = (12.0, 24.0), 0.3, 2
    mean, _ = e.predict(q)
    np.testing.assert_allclose(mean[0] - 12.0 * HORIZONS, mean[1] - 24.0 * HORIZONS, atol=1e-9)
    e1 = fit_expert(1, x, d, x[:300], d[:300], TrainSettings(batch=512, epochs=2, seed=0))
    assert e1.card['input_names'][0] == 'ego.speed'


@pytest.mark.torch
def test_each_recordings_stream_mean_is_removed_for_the_context_free_expert_only():
    from flash_ros.learning.training import stream_means, stream_offset, train_collection
    rng = np.random.default_rng(3)
    n = 4000
    x, d = _synthetic(n, 4)
    x[:, 1] = 0.0  # no acceleration: the residual is the noise plus the recording's stream mean
    d = np.maximum(x[:, :1] * HORIZONS + rng.normal(0, 0.2, (n, 5)), 0.0)
    source = np.where(rng.random(n) < 0.75, 'real:a', 'replica:b')
    shift = np.where(source == 'real:a', 2.0, -2.0)[:, None] * HORIZONS / 5.0  # speeding up / slowing down
    d = d + shift
    change = rng.random(n) < 0.2
    n_front = rng.integers(0, 2, n)
    n_side = np.where(change, rng.integers(0, 4, n), 0)
    means = stream_means(source, x, d, change)
    assert set(means) == {'real:a', 'replica:b'}
    np.testing.assert_allclose(means['real:a'], 2.0 * HORIZONS / 5.0, atol=0.05)
    np.testing.assert_allclose(means['replica:b'], -2.0 * HORIZONS / 5.0, atol=0.05)
    off = stream_offset(source, means)
    np.testing.assert_array_equal(stream_offset(np.array(['other']), means), 0.0)
    st = TrainSettings(256, 4, 3e-3, 0)
    experts = train_collection(x, d, change, n_front, n_side, x[:500], d[:500], change[:500],
                               n_front[:500], n_side[:500], st, st, jobs=1, min_samples=50, offset=off,
                               offset_v=off[:500])
    q = np.zeros((1, N_FEATURES))
    q[:, 0], q[:, 2] = 15.0, 2
    r0 = experts[0].predict(q)[0][0, -1] - 15.0 * 5
    r1 = experts[1].predict(q)[0][0, -1] - 15.0 * 5
    assert abs(r0) < 0.4, r0  # context-free: the recordings' means are gone
    assert abs(r1 - 1.0) < 0.4, r1  # with a vehicle in view: 0.75 * 2 - 0.25 * 2 at 5 s, as trained


@pytest.mark.torch
def test_a_model_of_another_feature_layout_is_refused(tmp_path):
    x, d = _synthetic(1000)
    experts = [fit_expert(0, x, d, x[:100], d[:100], TrainSettings(batch=512, epochs=1, seed=0))]
    experts += [widen(experts[0], i, 0) for i in range(1, N_EXPERTS)]
    ProfileModel(experts, fit_baselines(x[:, 0], x[:, 1], d)).save(tmp_path)
    ProfileModel.load(tmp_path)
    card = tmp_path / 'expert_03.json'
    doc = json.loads(card.read_text())
    doc['feature_layout'] = 1
    card.write_text(json.dumps(doc))
    with pytest.raises(ModelError, match=r'expert_03\.json: trained for feature layout 1'):
        ProfileModel.load(tmp_path)


def test_a_layout_2_card_reads_the_columns_it_was_trained_on(tmp_path):
    """A layout-2 card (no `stream_trend`) reads no stream-trend column and its expert loads: the shipped experts
    written as layout 2 (the context-free one, which reads the trend, without its two trend inputs) predict as
    the shipped ones wherever the trend is not read, whatever the trend block holds."""
    import shutil
    assert json.loads((BUNDLED_DIR / 'expert_00.json').read_text())['stream_trend'] is True
    shutil.copytree(BUNDLED_DIR, tmp_path / 'm')
    for i in range(N_EXPERTS):
        path = tmp_path / 'm' / f'expert_{i:02d}.json'
        doc = json.loads(path.read_text())
        if doc.pop('stream_trend'):
            arrays = dict(np.load(path.with_suffix('.npz')))
            for k in ('w1', 'x_mean', 'x_std'):
                arrays[k] = arrays[k][:-len(TREND_COLUMNS)]
            np.savez(path.with_suffix('.npz'), **arrays)
            doc['input_names'] = doc['input_names'][:-len(TREND_COLUMNS)]
        doc['feature_layout'] = 2
        path.write_text(json.dumps(doc))
        cols = card_columns(i, doc)
        assert cols.max() < TREND_START and cols.size == len(doc['input_names']), f'expert {i}'
    old, new = ProfileModel.load(tmp_path / 'm'), ProfileModel.load()
    assert all(e._cols.max() < TREND_START for e in old.experts)
    assert new.experts[0]._cols.max() > TREND_START
    rng = np.random.default_rng(3)
    n = 400
    x = rng.normal(size=(n, N_FEATURES))
    x[:, 0] = rng.uniform(5, 30, n)
    x[:, TREND_START + 1] = 1.0
    expert = rng.integers(0, N_EXPERTS, n)
    inputs = ProfileInputs(x, expert, expert >= 4, np.zeros(n, int), np.zeros(n, int))
    m_old, m_new = old.predict(inputs)[0], new.predict(inputs)[0]
    keep = expert > 0
    np.testing.assert_array_equal(m_old[keep], m_new[keep])
    assert not np.allclose(m_old[~keep], m_new[~keep])  # the trend the layout-2 one cannot read
    x[:, TREND_START:] = 0.0
    np.testing.assert_array_equal(old.predict(inputs)[0][keep], m_old[keep])
    assert list(card_columns(0, {'speed_level': False, 'stream_trend': True})[-2:]) == list(TREND_COLUMNS)


@pytest.mark.torch
def test_with_stream_trend_the_context_free_expert_also_learns_no_one_in_view():
    """`train --stream-trend`: the context-free expert's training and validation rows are its samples twice, the
    second time with the stream-trend block 0; it reads the block, and the flag tells "no one in view" from "a
    steady stream". The other experts neither read it nor get copies."""
    from flash_ros.learning.training import expert_rows, no_one_in_view, train_collection
    rng = np.random.default_rng(7)
    n = 6000
    x, d = _synthetic(n, 2)
    x[:, 1] = 0.0
    # the stream's trend drives the vehicle: +-1 m/s gain of the neighbours, d gains 0.5 * trend * t^2
    x[:, TREND_START] = rng.choice([-1.0, 1.0], n)
    x[:, TREND_START + 1] = 1.0
    d = np.maximum(x[:, :1] * HORIZONS + 0.5 * x[:, TREND_START:TREND_START + 1] * HORIZONS ** 2
                   + rng.normal(0, 0.2, (n, 5)), 0.0)
    change = rng.random(n) < 0.1
    n_front = rng.integers(0, 2, n)
    n_side = np.where(change, rng.integers(0, 4, n), 0)
    f0 = ~change & (n_front == 0)
    xe, de = expert_rows(EXPERTS[0], x, d, f0, stream_trend=True)
    k = int(f0.sum())
    assert len(xe) == len(de) == 2 * k
    np.testing.assert_array_equal(xe[:k], x[f0])
    np.testing.assert_array_equal(xe[k:], no_one_in_view(x[f0]))
    np.testing.assert_array_equal(xe[k:, TREND_COLUMNS], 0.0)
    np.testing.assert_array_equal(np.delete(xe[k:], TREND_COLUMNS, axis=1), np.delete(x[f0], TREND_COLUMNS, axis=1))
    np.testing.assert_array_equal(de[:k], de[k:])
    for spec, trend in ((EXPERTS[1], True), (EXPERTS[0], False)):
        xo, _ = expert_rows(spec, x, d, f0, stream_trend=trend)
        np.testing.assert_array_equal(xo, x[f0])
    st = TrainSettings(256, 6, 3e-3, 0, stream_trend=True)
    experts = train_collection(x, d, change, n_front, n_side, x[:600], d[:600], change[:600], n_front[:600],
                               n_side[:600], st, st, jobs=1, min_samples=50)
    c0, c1 = experts[0].card, experts[1].card
    assert c0['stream_trend'] is True and c0['input_names'][-2:] == ['stream.gain_2s', 'stream.in_view']
    # every follow sample, twice
    assert c0['train_samples'] == 2 * int((~change).sum()) and c0['val_samples'] == 2 * int((~change[:600]).sum())
    assert c1['stream_trend'] is False and not any(m.startswith('stream.') for m in c1['input_names'])
    assert c1['train_samples'] == int((~change & (n_front >= 1)).sum())
    q = np.zeros((3, N_FEATURES))
    q[:, 0], q[:, 2] = 15.0, 2
    q[:, TREND_START], q[:, TREND_START + 1] = (1.0, -1.0, 0.0), (1.0, 1.0, 0.0)
    r = experts[0].predict(q)[0][:, -1] - 15.0 * 5
    assert r[0] > 8.0 and r[1] < -8.0 and abs(r[2]) < 3.0, r  # +-12.5 m at 5 s; no one in view: the mean, 0


# --------------------------------------------------------------------------- architectures: depth, widths, components

def _random_expert(index, hidden, components, rng, residual=True):
    """An expert of the given architecture with random float32 weights (no training: torch-free)."""
    from flash_ros.profiles.experts import Expert, head_width
    from flash_ros.profiles.layout import FEATURE_LAYOUT
    card = {'residual_over_cv': residual, 'feature_layout': FEATURE_LAYOUT}
    f = len(card_columns(index, card))
    sizes = [f, *hidden, head_width(components)]
    z = np.float32
    w = [rng.normal(0, 1 / math.sqrt(a), (a, b)).astype(z) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    b = [rng.normal(0, 0.3, s).astype(z) for s in sizes[1:]]
    return Expert(index, w, b, rng.normal(0, 2, f).astype(z), rng.uniform(0.5, 3, f).astype(z),
                  rng.normal(0, 3, 5).astype(z), rng.uniform(0.5, 4, 5).astype(z), card, components=components)


def _reference(e, x):
    """Plain numpy: the network on explicitly normalised inputs, the mixture's moments per horizon (law of total
    variance, as the docs state it), the residual decoding and the safety net (envelope, non-decreasing)."""
    z = (x[:, card_columns(e.index, e.card)].astype(np.float64) - e.x_mean) / e.x_std
    for w, b in zip(e.weights[:-1], e.biases[:-1], strict=True):
        z = np.maximum(z @ w.astype(np.float64) + b, 0.0)
    head = z @ e.weights[-1].astype(np.float64) + e.biases[-1]
    m = e.components
    comp = head[:, :10 * m].reshape(-1, m, 10)
    mu, sd = comp[:, :, :5], np.exp(np.clip(comp[:, :, 5:], -7, 7))
    if m == 1:
        pi = np.ones((len(x), 1))
    else:
        logit = head[:, 10 * m:]
        pi = np.exp(logit - logit.max(axis=1, keepdims=True))
        pi /= pi.sum(axis=1, keepdims=True)
    mean_n = (pi[:, :, None] * mu).sum(axis=1)
    var_n = (pi[:, :, None] * (sd ** 2 + mu ** 2)).sum(axis=1) - mean_n ** 2
    v = np.maximum(x[:, :1].astype(np.float64), 0.0)
    cv = v * HORIZONS if e.card.get('residual_over_cv', True) else 0.0
    d = cv + e.y_mean + e.y_std * mean_n
    t_stop = np.minimum(HORIZONS, v / 9.0)
    d = np.clip(d, v * t_stop - 4.5 * t_stop ** 2, v * HORIZONS + 2.0 * HORIZONS ** 2)
    return head, np.maximum.accumulate(d, axis=1), e.y_std.astype(np.float64) ** 2 * var_n


def _rows(n, rng):
    x = rng.normal(0, 2, (n, N_FEATURES))
    x[:, 0] = rng.uniform(0, 35, n)
    x[rng.random(x.shape) < 0.3] = 0.0  # absent features, as in real rows
    return x


@pytest.mark.parametrize(('hidden', 'components'), [((32,), 1), ((32,), 2), ((16, 24, 8), 1), ((48, 16, 40), 3),
                                                    ((64, 32), 2), ((128,), 3)])
def test_kernel_equals_a_numpy_network_and_mixture_moments(hidden, components):
    rng = np.random.default_rng(len(hidden) * 10 + components)
    e = _random_expert(5, hidden, components, rng)
    assert e.hidden == hidden and e.components == components
    x = _rows(400, rng)
    head, mean, var = _reference(e, x)
    np.testing.assert_allclose(e.raw_head(x), head, rtol=1e-9, atol=1e-9)
    got_mean, got_var = e.predict(x)
    np.testing.assert_allclose(got_mean, mean, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(got_var, var, rtol=1e-7, atol=1e-9)
    assert np.all(got_var > 0) and np.all(np.diff(got_mean, axis=1) >= 0)
    if components > 1:  # the mixture's variance is more than its mean component variance where the means differ
        assert np.any(got_var > 1.01 * (e.y_std ** 2 * np.exp(2 * np.clip(head[:, 5:10], -7, 7))))


def test_a_model_mixing_architectures_runs_each_row_through_its_own():
    """One kernel call over experts of different depths, widths and components (what a search can choose per
    expert) equals each expert alone; float32 rows (the node) too."""
    rng = np.random.default_rng(7)
    archs = [((64, 32), 1), ((32,), 2), ((16, 24, 8), 3), ((128, 64, 32), 1), ((8,), 1)]
    experts = [_random_expert(i, *archs[i % len(archs)], rng, residual=i != 3) for i in range(N_EXPERTS)]
    model = ProfileModel(experts, Baselines(np.ones(5), np.ones(5), 1.0))
    x = _rows(600, rng)
    x[1::7] = x[0::7][:len(x[1::7])]  # repeated rows (the kernel copies a row equal to the one before)
    expert = rng.integers(0, N_EXPERTS, 600)
    expert[1::7] = expert[0::7][:len(expert[1::7])]
    for dt in (np.float64, np.float32):
        xs = x.astype(dt)
        mean, var = model.predict(ProfileInputs(xs, expert, expert >= 4, np.zeros(600, int), np.zeros(600, int)))
        for i, e in enumerate(experts):
            rows = expert == i
            if rows.any():
                want = _reference(e, xs[rows])
                np.testing.assert_allclose(mean[rows], want[1], rtol=1e-9, atol=1e-7, err_msg=f'expert {i}')
                np.testing.assert_allclose(var[rows], want[2], rtol=1e-7, atol=1e-9, err_msg=f'expert {i}')


def test_density_is_the_mixture_whose_moments_predict_gives():
    rng = np.random.default_rng(11)
    archs = [((32,), 1), ((32, 16), 2), ((16,), 3)]
    experts = [_random_expert(i, *archs[i % 3], rng) for i in range(N_EXPERTS)]
    model = ProfileModel(experts, Baselines(np.ones(5), np.ones(5), 1.0))
    x = _rows(500, rng)
    expert = rng.integers(0, N_EXPERTS, 500)
    inputs = ProfileInputs(x, expert, expert >= 4, np.zeros(500, int), np.zeros(500, int))
    mean, var, mix = model.density(inputs)
    np.testing.assert_array_equal(mean, model.predict(inputs)[0])
    assert mix.weight.shape == (500, 3) and mix.mean.shape == mix.var.shape == (500, 3, 5)
    np.testing.assert_allclose(mix.weight.sum(axis=1), 1.0, rtol=1e-12)
    ncomp = np.array([experts[i].components for i in expert])
    for c in (1, 2):
        assert np.all(mix.weight[ncomp <= c, c] == 0.0)
    m1 = ncomp == 1  # one component: exactly the profile's mean and variance
    np.testing.assert_array_equal(mix.mean[m1, 0], mean[m1])
    np.testing.assert_array_equal(mix.var[m1, 0], var[m1])
    # the mixture's moments are predict's (the mean moved by the safety net with its components)
    mm = (mix.weight[:, :, None] * mix.mean).sum(axis=1)
    mv = (mix.weight[:, :, None] * (mix.var + mix.mean ** 2)).sum(axis=1) - mm ** 2
    np.testing.assert_allclose(mm, mean, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(mv, var, rtol=1e-6, atol=1e-6)


def _save_legacy(model, d):
    """The model as files of the fixed 64-32, M = 1 architecture: no `hidden` / `components` arrays or card keys."""
    model.save(d)
    for e in model.experts:
        np.savez(d / f'expert_{e.index:02d}.npz', **e.arrays())
        card = json.loads((d / f'expert_{e.index:02d}.json').read_text())
        card.pop('hidden', None)
        card.pop('components', None)
        (d / f'expert_{e.index:02d}.json').write_text(json.dumps(card))


def test_an_old_format_file_loads_as_64_32_with_one_component(tmp_path):
    bundled = ProfileModel.load()
    _save_legacy(bundled, tmp_path)
    with np.load(tmp_path / 'expert_04.npz') as z:
        assert set(z.files) == {'w1', 'b1', 'w2', 'b2', 'w3', 'b3', 'x_mean', 'x_std', 'y_mean', 'y_std'}
    old = ProfileModel.load(tmp_path)
    assert all(e.hidden == (64, 32) and e.components == 1 for e in old.experts)
    rng = np.random.default_rng(3)
    x = _rows(300, rng).astype(np.float32)
    expert = rng.integers(0, N_EXPERTS, 300)
    inputs = ProfileInputs(x, expert, expert >= 4, np.zeros(300, int), np.zeros(300, int))
    for a, b in zip(old.predict(inputs), bundled.predict(inputs), strict=True):
        np.testing.assert_array_equal(a, b)
    # saved again, the files say what they are
    old.save(tmp_path / 'new')
    with np.load(tmp_path / 'new' / 'expert_04.npz') as z:
        assert z['hidden'].tolist() == [64, 32] and int(z['components']) == 1


def test_a_bad_or_unsupported_architecture_is_refused_naming_the_file(tmp_path):
    rng = np.random.default_rng(4)
    experts = [_random_expert(i, (16, 8), 2, rng) for i in range(N_EXPERTS)]
    ProfileModel(experts, Baselines(np.ones(5), np.ones(5), 1.0)).save(tmp_path)
    loaded = ProfileModel.load(tmp_path)
    assert loaded.experts[6].hidden == (16, 8) and loaded.experts[6].components == 2
    good = dict(np.load(tmp_path / 'expert_06.npz'))
    cases = [({'hidden': np.array([16, 8, 8, 8])}, r'expert_06\.npz: unsupported architecture: hidden \[16, 8, 8, 8\]'),
             ({'components': np.array(4)}, r'expert_06\.npz: unsupported architecture: .*components 4'),
             ({'hidden': np.array([16.0, 8.0])}, r'expert_06\.npz: unsupported architecture'),
             ({'components': np.array(1)}, r'expert_06\.npz: expert 6: head w3 has 22 outputs, M = 1 needs 10'),
             ({'hidden': np.array([16])}, r"expert_06\.npz: expert weight file has layers \['b3', 'w3'\] beyond"),
             ({'hidden': np.array([16, 9])}, r'expert_06\.npz: hidden says \[16, 9\], the weights have layers of '
                                             r'\[16, 8\]')]
    for change, message in cases:
        np.savez(tmp_path / 'expert_06.npz', **{**good, **change})
        with pytest.raises(ModelError, match=message):
            ProfileModel.load(tmp_path)
    np.savez(tmp_path / 'expert_06.npz', **{k: v for k, v in good.items() if k != 'components'})
    with pytest.raises(ModelError, match=r'expert_06\.npz: expert weight file has `hidden` but not `components`'):
        ProfileModel.load(tmp_path)
    np.savez(tmp_path / 'expert_06.npz', **{k: v for k, v in good.items() if k != 'w3'})
    with pytest.raises(ModelError, match=r"expert_06\.npz: expert weight file lacks array 'w3'"):
        ProfileModel.load(tmp_path)
    np.savez(tmp_path / 'expert_06.npz', **good)
    card = json.loads((tmp_path / 'expert_06.json').read_text())
    (tmp_path / 'expert_06.json').write_text(json.dumps({**card, 'components': 3}))
    with pytest.raises(ModelError, match=r'expert_06\.json: components 3, its weight file expert_06\.npz has 2'):
        ProfileModel.load(tmp_path)


# --------------------------------------------------------------------------- mixtures: training, storage, scoring

def _bimodal(n, seed):
    """Half the vehicles accelerate at +2, half brake at -2 m/s^2, nothing in the features tells which: two modes."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, N_FEATURES), np.float32)
    x[:, 0] = rng.uniform(15, 30, n)
    x[:, 1] = rng.normal(0, 0.5, n)
    x[:, 2] = 2
    sign = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    dist = x[:, :1] * HORIZONS + sign * HORIZONS ** 2 + rng.normal(0, 0.3, (n, 5)) * HORIZONS
    return x, dist


@pytest.fixture(scope='module')
def mixture_expert():
    x, d = _bimodal(4000, 0)
    xv, dv = _bimodal(1500, 1)
    st = TrainSettings(batch=128, epochs=4, lr=3e-3, seed=0, hidden=(32, 16), components=2)
    return fit_expert(1, x, d, xv, dv, st), (xv, dv)


@pytest.mark.torch
def test_mdn_nll_of_a_mixture_is_torchs_mixture_density():
    from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal
    rng = np.random.default_rng(2)
    for m in (2, 3):
        out = torch.tensor(rng.normal(0, 1.5, (9, 11 * m)), dtype=torch.float64)
        y = torch.tensor(rng.normal(0, 2, (9, 5)), dtype=torch.float64)
        comp = out[:, :10 * m].reshape(9, m, 10)
        dens = MixtureSameFamily(Categorical(logits=out[:, 10 * m:]),
                                 Independent(Normal(comp[..., :5], torch.exp(comp[..., 5:])), 1))
        assert float(mdn_nll(out, y, components=m)) == pytest.approx(float(-dens.log_prob(y).mean()), rel=1e-12)
    out = torch.tensor(rng.normal(size=(4, 10)))
    with pytest.raises(ValueError, match='M = 2 needs 22 outputs, got 10'):
        mdn_nll(out, y[:4], components=2)


@pytest.mark.torch
def test_a_two_component_expert_beats_one_on_two_modes_and_round_trips_save_load(mixture_expert, tmp_path):
    e, (xv, dv) = mixture_expert
    assert e.hidden == (32, 16) and e.components == 2 and e.weights[-1].shape == (16, 22)
    assert e.card['hidden'] == [32, 16] and e.card['components'] == 2
    assert e.card['architecture'].endswith('-32-16 ReLU, MDN M=2 diagonal over 5 distances')
    x, d = _bimodal(4000, 0)
    one = fit_expert(1, x, d, xv, dv, TrainSettings(batch=128, epochs=4, lr=3e-3, seed=0, hidden=(32, 16)))
    assert e.card['val_nll'] < one.card['val_nll'] - 1.0  # the mixture finds the two modes
    experts = [widen(e, i, 0) if i != 1 else e for i in range(N_EXPERTS)]
    experts[0] = fit_expert(0, x, d, xv, dv, TrainSettings(batch=512, epochs=1, seed=0))  # M = 1 beside M = 2
    model = ProfileModel(experts, fit_baselines(x[:, 0], x[:, 1], d))
    model.save(tmp_path)
    with np.load(tmp_path / 'expert_01.npz') as z:
        assert z['hidden'].tolist() == [32, 16] and int(z['components']) == 2
    loaded = ProfileModel.load(tmp_path)
    assert loaded.experts[1].components == 2 and loaded.experts[1].hidden == (32, 16)
    assert loaded.experts[7].components == 2 and loaded.experts[0].components == 1
    expert = np.arange(len(xv)) % N_EXPERTS
    inputs = ProfileInputs(xv, expert, expert >= 4, np.zeros(len(xv), int), np.zeros(len(xv), int))
    for a, b in zip(model.density(inputs)[:2], loaded.density(inputs)[:2], strict=True):
        np.testing.assert_array_equal(a, b)
    mix_a, mix_b = model.density(inputs)[2], loaded.density(inputs)[2]
    for name in ('weight', 'mean', 'var'):
        np.testing.assert_array_equal(getattr(mix_a, name), getattr(mix_b, name))


@pytest.mark.torch
def test_the_mixture_nll_of_the_scoring_code_is_torchs_loss(mixture_expert):
    """On the same rows: the joint NLL of `scoring` equals the training loss (the card's validation NLL), the
    per-horizon NLL torch's 1-D mixture density, and `score` takes the mixture, not its moments."""
    from torch.distributions import Categorical, MixtureSameFamily, Normal

    from flash_ros.learning.samples import Samples
    from flash_ros.learning.scoring import joint_mixture_nll, mixture_nll, predictions, score
    e, (xv, dv) = mixture_expert
    experts = [widen(e, i, 0) if i != 1 else e for i in range(N_EXPERTS)]
    model = ProfileModel(experts, Baselines(np.ones(5), np.ones(5), 1.0))
    n = len(xv)
    inputs = ProfileInputs(xv, np.ones(n, np.int64), np.zeros(n, bool), np.ones(n, int), np.zeros(n, int))
    mean, var, mix = model.density(inputs)
    # torch: the network in float64 on the normalised inputs and residuals, the loss plus the units' log-Jacobian
    cols = card_columns(1, e.card)
    net = MDN(len(cols), hidden=e.hidden, components=2).double()
    for layer, w, b in zip([m for m in net.net if isinstance(m, torch.nn.Linear)], e.weights, e.biases, strict=True):
        layer.weight.data = torch.tensor(w.T, dtype=torch.float64)
        layer.bias.data = torch.tensor(b, dtype=torch.float64)
    z = torch.tensor((xv[:, cols].astype(np.float64) - e.x_mean) / e.x_std)
    r = dv - xv[:, :1].astype(np.float64) * HORIZONS
    yn = torch.tensor((r - e.y_mean) / e.y_std.astype(np.float64))
    with torch.no_grad():
        out = net(z)
        loss = float(mdn_nll(out, yn, components=2)) + float(np.log(e.y_std.astype(np.float64)).sum())
    assert np.all(mix.mean.sum(axis=1) != 0) and np.allclose((mix.weight[:, :, None] * mix.mean).sum(1), mean)
    shifted = np.abs((mix.weight[:, :, None] * mix.mean).sum(1) - (xv[:, :1] * HORIZONS + e.y_mean + e.y_std * (
        torch.softmax(out[:, 20:], 1).numpy()[:, :, None] * out[:, :20].reshape(n, 2, 10).numpy()[:, :, :5]).sum(1)))
    assert shifted.max() < 1e-6  # the safety net moved no row here: the mixture is the network's
    assert joint_mixture_nll(dv, mix).mean() == pytest.approx(loss, rel=1e-9)
    assert joint_mixture_nll(dv, mix).mean() == pytest.approx(e.card['val_nll'], abs=2e-3)  # float32, 4 decimals
    comp = out[:, :20].reshape(n, 2, 10)
    ys, cv = torch.tensor(e.y_std, dtype=torch.float64), torch.tensor(xv[:, :1] * HORIZONS, dtype=torch.float64)
    d_mu = cv[:, None, :] + torch.tensor(e.y_mean, dtype=torch.float64) + ys * comp[..., :5]
    dens = MixtureSameFamily(Categorical(logits=out[:, 20:].unsqueeze(1).expand(n, 5, 2)),
                             Normal(d_mu.transpose(1, 2), (ys * torch.exp(comp[..., 5:])).transpose(1, 2)))
    want = -dens.log_prob(torch.tensor(dv)).numpy()
    np.testing.assert_allclose(mixture_nll(dv, mix), want, rtol=1e-9)
    # `score` of the expert: the mixture's NLL, lower here than the moment-matched Gaussian's
    samples = Samples(inputs, dv, np.arange(n), np.zeros(n, int), np.full(n, 'x'), np.ones(n, np.int8))
    sc = score(predictions(model, samples), dv)
    np.testing.assert_allclose(sc.mnll('Flash MoE'), want.mean(axis=0), rtol=1e-9)
    assert sc.mnll('Flash MoE').mean() < gaussian_nll(dv, mean, var).mean() - 0.2
    # one component: exactly the Gaussian NLL
    e0 = fit_expert(0, *_bimodal(1000, 2), xv[:200], dv[:200], TrainSettings(batch=256, epochs=1, seed=0))
    m1 = ProfileModel([e0] + [widen(e0, i, 0) for i in range(1, N_EXPERTS)], model.baselines)
    mean1, var1, mix1 = m1.density(inputs)
    assert mix1.weight.shape == (n, 1)
    np.testing.assert_array_equal(mixture_nll(dv, mix1), gaussian_nll(dv, mean1, var1))
