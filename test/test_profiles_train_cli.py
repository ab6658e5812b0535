"""`train` end to end on small real and replica data: what the cards say of the context-free decisions."""

import json

import numpy as np
import pytest

from flash_ros.cli import train
from flash_ros.frame import MODELS_DIR
from flash_ros.profiles.experts import ProfileModel
from flash_ros.profiles.layout import N_FEATURES

pytestmark = pytest.mark.torch


def _cards(folder):
    return [json.loads((folder / f'expert_{i:02d}.json').read_text()) for i in range(20)]


def test_train_defaults_are_the_shipped_experts_settings():
    """`train` given only its sources and folder (as `make models` runs it) trains with the settings the shipped
    experts' cards record: data, weights, strides, decisions, architecture and optimiser, per family."""
    args = train.parse_args(['--replica', 'data/replica', '--us101', 'us101.csv.gz', '--out', 'models'])
    cards = _cards(MODELS_DIR)
    data = cards[0]['data']
    assert all(c['data'] == data for c in cards)
    assert (args.real_weight, args.smooth_frames, args.real_changes) == (
        data['real_weight'], data['smooth_frames'], data['real_changes'])
    assert (args.follow_stride, args.change_stride) == (data['follow_stride'], data['change_stride'])
    follow, change = train.family_settings(args)
    for i, c in enumerate(cards):
        s = follow if c['family'] == 'follow-lane' else change
        assert (s.batch, s.epochs, s.lr, list(s.hidden), s.components) == (
            c['batch'], c['epochs'], c['lr'], c['hidden'], c['components']), c['name']
        assert s.residual is c['residual_over_cv'] and args.seed + i == c['seed'], c['name']
    # the decisions of the context-free expert (no speed level, the stream trend read) and of the others
    assert s.speed_level is None and cards[0]['speed_level'] is False and all(c['speed_level'] for c in cards[1:])
    assert follow.stream_trend is True and cards[0]['stream_trend'] is True
    assert not any(c['stream_trend'] for c in cards[1:])


def test_train_records_the_context_free_decisions_and_their_ablations(shared_ngsim, tmp_path):
    us101 = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    common = ['--replica', str(shared_ngsim / 'replica'), '--us101', str(us101), '--cache', str(tmp_path / 'cache'),
              '--follow-stride', '30', '--change-stride', '10', '--follow-epochs', '1', '--change-epochs', '1',
              '--real-weight', '2', '--jobs', '1', '--no-stream-trend', '--real-changes', '0']
    assert train.main([*common, '--out', str(tmp_path / 'shipped'), '--smooth-frames', '21']) == 0
    cards = _cards(tmp_path / 'shipped')
    c0 = cards[0]
    assert c0['feature_layout'] == 3 and c0['speed_level'] is False and 'ego.speed' not in c0['input_names']
    assert c0['stream_trend'] is False and not any(n.startswith('stream.') for n in c0['input_names'])
    assert all(c['speed_level'] for c in cards[1:] if 'fallback_of' not in c)
    real = 'real:us101_subset_0750am-0805am'
    assert set(c0['data']['sources']) >= {real, real + ':smooth21'} and c0['data']['smooth_frames'] == [21]
    means = c0['stream_mean_removed']
    assert set(means) >= {real, real + ':smooth21'} and all(len(v) == 5 for v in means.values())
    assert means[real][4] > 0.5  # the real training vehicles' stream sped up (+2.25 m at 5 s at full stride)
    assert all('stream_mean_removed' not in c for c in cards[1:])
    model = ProfileModel.load(tmp_path / 'shipped')
    assert model.experts[0].w1.shape[0] == len(c0['input_names']) == 5
    # the ablations: speed level read, the stream mean kept, no smoothed copies
    assert train.main([*common, '--out', str(tmp_path / 'ablated'), '--smooth-frames', '--speed-level',
                       '--keep-stream-mean']) == 0
    a0 = _cards(tmp_path / 'ablated')[0]
    assert a0['speed_level'] is True and a0['input_names'][0] == 'ego.speed'
    assert a0['stream_mean_removed'] == {} and a0['data']['smooth_frames'] == []
    assert not any(k.endswith(':smooth21') for k in a0['data']['sources'])
    # the smoothed copies train the context-free expert only
    ablated = _cards(tmp_path / 'ablated')
    assert c0['train_samples'] > a0['train_samples']
    assert [c['train_samples'] for c in cards[1:]] == [c['train_samples'] for c in ablated[1:]]
    assert cards[1]['val_samples'] == ablated[1]['val_samples']
    a = ProfileModel.load(tmp_path / 'ablated')
    x = np.zeros((1, N_FEATURES))
    x[0, 0], x[0, 2] = 10.0, 2
    assert a.experts[0].w1.shape[0] == 6 and np.isfinite(a.experts[0].predict(x)[0]).all()
    # --stream-trend: the context-free expert reads the trend block and learns every sample twice (the second time
    # with no one in view); with --keep-stream-mean its recordings' means stay; the other experts are as shipped
    assert train.main([*common, '--out', str(tmp_path / 'trend'), '--smooth-frames', '21', '--stream-trend',
                       '--keep-stream-mean']) == 0
    trend = _cards(tmp_path / 'trend')
    t0 = trend[0]
    assert t0['stream_trend'] is True and t0['input_names'][-2:] == ['stream.gain_2s', 'stream.in_view']
    assert t0['train_samples'] == 2 * c0['train_samples'] and 'no_one_in_view_copies' in t0
    assert t0['stream_mean_removed'] == {}
    assert all(c['stream_trend'] is False for c in trend[1:] if 'fallback_of' not in c)
    assert [c['train_samples'] for c in trend[1:]] == [c['train_samples'] for c in cards[1:]]
    t = ProfileModel.load(tmp_path / 'trend')
    assert t.experts[0].w1.shape[0] == 7
    x[0, -1] = 1.0
    assert np.isfinite(t.experts[0].predict(x)[0]).all()


def test_train_teaches_the_change_experts_real_changes_without_the_speed_level(shared_ngsim, tmp_path):
    us101 = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    common = ['--replica', str(shared_ngsim / 'replica'), '--us101', str(us101), '--cache', str(tmp_path / 'cache'),
              '--follow-stride', '30', '--change-stride', '10', '--follow-epochs', '1', '--change-epochs', '1',
              '--real-weight', '2', '--smooth-frames', '--jobs', '1', '--real-changes', '0']
    assert train.main([*common, '--out', str(tmp_path / 'plain')]) == 0
    assert train.main([*common, '--out', str(tmp_path / 'real'), '--real-changes', '3',
                       '--change-without-speed-level']) == 0
    plain, real = _cards(tmp_path / 'plain'), _cards(tmp_path / 'real')
    own = [i for i in range(4, 20) if 'fallback_of' not in real[i]]
    assert own and all(real[i]['speed_level'] is False and 'ego.speed' not in real[i]['input_names'] for i in own)
    assert all(plain[i]['speed_level'] is True for i in own)
    assert all(real[i]['speed_level'] is True for i in range(1, 4))  # the follow-lane family keeps it
    source = real[0]['data']['sources']['changes:us101_subset_0750am-0805am']
    assert source['samples'] == source['change_samples'] > 0 and real[0]['data']['real_changes'] == 3
    assert 'changes:us101_subset_0750am-0805am' not in plain[0]['data']['sources']
    # the real change-lane samples train the change experts only, three times over
    assert [real[i]['train_samples'] for i in range(4)] == [plain[i]['train_samples'] for i in range(4)]
    assert sum(real[i]['train_samples'] for i in own) > sum(plain[i]['train_samples'] for i in own)
    x = np.zeros((1, N_FEATURES))
    x[0, 0], x[0, 2] = 25.0, 2
    model = ProfileModel.load(tmp_path / 'real')
    assert model.experts[4].w1.shape[0] == len(real[4]['input_names'])
    assert np.isfinite(model.experts[4].predict(x)[0]).all()


def test_train_search_reports_every_trial_and_the_choice_per_expert(shared_ngsim, tmp_path, capsys):
    common = ['--replica', str(shared_ngsim / 'replica'), '--cache', str(tmp_path / 'cache'), '--follow-stride', '30',
              '--change-stride', '10', '--follow-epochs', '1', '--change-epochs', '1', '--jobs', '1']
    assert train.main([*common, '--out', str(tmp_path / 'search'), '--search', '2', '--search-seed', '1']) == 0
    summary = json.loads(capsys.readouterr().out)
    trials = summary['search']['trials']
    assert [t['trial'] for t in trials] == [0, 1]
    assert trials[0]['follow']['hidden'] == [64, 32] and trials[0]['follow']['components'] == 1
    for t in trials:
        assert t['val_samples'] > 0 and np.isfinite(t['val_nll']) and len(t['val_rmse']) == 5
        assert all(0 < v < 50 for v in t['val_rmse']) and t['val_rmse'] == sorted(t['val_rmse'])
    cards = _cards(tmp_path / 'search')
    for c in cards:
        if 'fallback_of' in c:
            continue
        cands = c['search']['candidates']
        assert len(cands) == 2 and c['search']['chosen_trial'] == min(range(2), key=lambda k: cands[k]['val_nll'])
        assert len(c['val_rmse']) == 5
    assert set(summary['search']['chosen']) == {c['name'] for c in cards}


def test_train_takes_the_architecture_of_every_expert(capsys):
    args = train.parse_args(['--replica', 'r', '--out', 'o', '--hidden', '128', '32', '--components', '2'])
    assert args.hidden == [128, 32] and args.components == 2
    args = train.parse_args(['--replica', 'r', '--out', 'o'])
    assert args.hidden is None and args.components == 1  # the shipped 64-32, M = 1
    for argv, message in ((['--hidden', '64', '64', '64', '64'], '--hidden 64 64 64 64: give 1 to 3 positive widths'),
                          (['--hidden', '0'], '--hidden 0: give 1 to 3'), (['--components', '4'], 'supported 1 to 3')):
        with pytest.raises(SystemExit) as exc:
            train.parse_args(['--replica', 'r', '--out', 'o', *argv])
        assert exc.value.code == 2 and message in capsys.readouterr().err
