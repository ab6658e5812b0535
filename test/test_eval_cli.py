"""`evaluate` end to end on the real I-80 scene bag with the shared Predictor's baselines (fast)."""

import json

import numpy as np
import pytest

from flash_ros.cli import evaluate
from flash_ros.cli.ngsim_to_bag import convert

I80 = 'i80/i80_0400-0415_scene_200veh_10s.csv.gz'


@pytest.fixture(scope='module')
def scene_bag(shared_ngsim, tmp_path_factory):
    out = tmp_path_factory.mktemp('cli') / 'i80_scene'
    convert([shared_ngsim / I80], out, site='i80', data='real NGSIM', progress=False, log=lambda *_: None)
    return out


def run(tmp_path, name, args):
    out = tmp_path / f'{name}.json'
    md = tmp_path / f'{name}.md'
    assert evaluate.main(args + ['--json', str(out), '--markdown', str(md), '--quiet']) == 0
    return json.loads(out.read_text()), md.read_text()


def test_report_structure_and_same_windows(scene_bag, tmp_path):
    doc, md = run(tmp_path, 'a', [str(scene_bag), '--run', '--methods', 'cv,da', '--split', 'all', '--jobs', '1'])
    assert doc['windows'] == 200 * 7 and doc['data'] == ['real NGSIM']
    assert set(doc['methods']) == {'cv', 'da'}
    for m in ('cv', 'da'):
        r = doc['methods'][m]
        assert len(r['rmse']) == 5 and len(r['fde']) == 5
        assert r['counts'] == [1400, 1200, 1000, 800, 600]
        assert all(a < b for a, b in zip(r['rmse'], r['rmse'][1:], strict=False))  # error grows with horizon
        assert all(f <= e + 1e-12 for f, e in zip(r['fde'], r['rmse'], strict=True))  # mean <= RMS
        assert all(f <= e + 1e-12 for f, e in zip(r['min_fde'], r['fde'], strict=True))
    assert doc['methods']['cv']['rmse_ratio_cv'] == [1.0] * 5
    follow, change = doc['strata']['follow_lane'], doc['strata']['change_lane']
    assert follow['windows'] + change['windows'] == doc['windows'] and change['windows'] > 0
    assert '| cv |' in md and 'real NGSIM' in md and 'ratio to CV' in md
    # feasibility and calibration, per method and for the truth (real NGSIM: noisy positions, high jerk rates)
    for m in ('cv', 'da'):
        r = doc['methods'][m]
        assert len(r['coverage_50']) == len(r['coverage_95']) == len(r['coverage_mixture_95']) == 5
        assert all(a <= b for a, b in zip(r['coverage_50'], r['coverage_95'], strict=True))
        v = r['violations']
        assert v['trajectories'] == doc['windows'] and v['accel_limit'] == 8.0
        assert v['lon_accel']['steps_judged'] == doc['windows'] * 24  # every predicted point, 5 s
    assert doc['methods']['cv']['violations']['lat_accel']['steps'] == 0  # a straight line
    truth = doc['ground_truth']['violations']
    assert truth['lon_jerk']['steps'] > doc['methods']['cv']['violations']['lon_jerk']['steps']
    assert 0 < truth['lon_accel']['steps_judged'] < doc['windows'] * 24  # the truth ends where the track does
    assert len(doc['calibration']['reliability']['cv']) == len(doc['calibration']['levels'])
    assert '## Physical feasibility' in md and '## Calibration' in md and '| ground truth (1400) |' in md


def test_parallel_equals_serial_and_protocol_differs_from_stream_setting(scene_bag, tmp_path):
    args = [str(scene_bag), '--run', '--methods', 'cv', '--split', 'all']
    one, _ = run(tmp_path, 'one', args + ['--jobs', '1'])
    two, _ = run(tmp_path, 'two', args + ['--jobs', '2'])
    assert one['methods'] == two['methods']
    stream, _ = run(tmp_path, 'stream', args + ['--jobs', '1', '--mode', 'stream'])
    assert stream['settings']['mode'] == 'stream' and one['settings']['mode'] == 'protocol'
    assert stream['windows'] == one['windows']


def test_ngsim_file_input_matches_bag(scene_bag, shared_ngsim, tmp_path):
    bag, _ = run(tmp_path, 'bag', [str(scene_bag), '--methods', 'cv', '--split', 'all', '--jobs', '1'])
    csv, _ = run(tmp_path, 'csv', [str(shared_ngsim / I80), '--methods', 'cv', '--split', 'all', '--jobs', '1'])
    assert bag['windows'] == csv['windows']
    assert np.allclose(bag['methods']['cv']['rmse'], csv['methods']['cv']['rmse'], rtol=1e-6)


def test_errors_name_the_problem(scene_bag, tmp_path, capsys):
    assert evaluate.main([str(scene_bag), '--methods', 'lstm']) == 2
    assert 'unknown' in capsys.readouterr().err
    assert evaluate.main([str(scene_bag), '--predictions', str(scene_bag), '--mode', 'protocol']) == 2
    assert 'stream' in capsys.readouterr().err
    assert evaluate.main([str(tmp_path / 'nothing'), '--methods', 'cv']) == 2
    assert 'not found' in capsys.readouterr().err


@pytest.mark.parametrize('method', ['cv', 'da'])
def test_memoryless_baselines_merged_runs_equal_protocol_runs(scene_bag, method):
    """The evaluator merges overlapping protocol runs of CV / DA: valid only while they keep no state."""
    from flash_ros.config import PredictorConfig
    from flash_ros.evaluation import evaluator as E
    scene = E.scene_from_bag(scene_bag)
    wins = E.scene_windows(scene, 'all', 5)
    base = E.plan_runs(scene, wins, 'protocol', isolate=False)
    merged = E.merge_runs(base)
    assert len(merged) == 1 and len(base) == 14 and merged[0].steps < sum(r.steps for r in base)
    make = E.default_factory(PredictorConfig(site='i80'))
    a, _, _ = E.execute_runs(scene, wins, base, make(method), 'base')
    b, _, _ = E.execute_runs(scene, wins, merged, make(method), 'merged')
    assert a.found.all() and b.found.all()
    assert np.array_equal(a.ml, b.ml, equal_nan=True) and np.array_equal(a.nll, b.nll, equal_nan=True)


def test_workers_fork_from_a_single_threaded_process():
    """tqdm's monitor thread is ended before the fork (Python 3.12 warns: a fork beside threads can deadlock)."""
    import io

    from tqdm import tqdm

    from flash_ros.evaluation.evaluator import _stop_tqdm_monitor
    tqdm.monitor_interval, before = 10, tqdm.monitor_interval
    try:
        with tqdm(total=1, file=io.StringIO()):
            monitor = tqdm.monitor
            assert monitor is not None and monitor.is_alive()
            _stop_tqdm_monitor()
            assert not monitor.is_alive()
    finally:
        tqdm.monitor_interval = before
