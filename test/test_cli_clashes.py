"""Every CLI refuses an option that its other options would make it ignore: exit 2 with a message saying why.

Each case runs the tool's real `main` (what the console script calls); the refusal comes from argparse
before any input is read, so the inputs need not exist. One case runs the module as a process.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from flash_ros.cli import draw_map, evaluate, replay, train

NGSIM = 'us101_subset.csv.gz'  # an NGSIM-file input by its name
BAG = 'some_bag'  # a bag input

CLASHES = [
    (evaluate, [NGSIM, '--isolate', '--leaders-from-headway'],
     '--isolate predicts each vehicle alone, so the leaders that --leaders-from-headway adds would be dropped'),
    (evaluate, [BAG, '--leaders-from-headway'], '--leaders-from-headway reconstructs leaders of NGSIM-file inputs'),
    (evaluate, [BAG, '--site', 'us101'], '--site names the site of NGSIM-file inputs and all inputs are bags'),
    (evaluate, [BAG, '--predictions-topic', '/p'], '--predictions-topic: only for recorded --predictions'),
    (evaluate, [BAG, '--recorded-method', 'cv'], '--recorded-method: only for recorded --predictions'),
    (evaluate, [BAG, '--predictions', BAG, '--mode', 'stream', '--isolate'],
     'the recorded --predictions were made with every neighbour'),
    (evaluate, [BAG, '--title', 'T', '--json', 'x.json'], '--title titles the Markdown report and the plots'),
    (replay, [BAG, '--wait-timeout', '5'], '--wait-timeout bounds the wait for subscribers'),
    (train, ['--replica', 'r', '--out', 'o', '--search-budget', '60'],
     '--search-budget: steer the hyper-parameter search, which only --search N (N > 0) runs'),
    (train, ['--replica', 'r', '--out', 'o', '--search', '0', '--search-seed', '3'], '--search-seed: steer'),
    (train, ['--replica', 'r', '--out', 'o', '--real-weight', '5', '--smooth-frames'],
     '--real-weight and --smooth-frames: weight and smooth the real US-101 samples, which only --us101 CSV reads'),
    (train, ['--replica', 'r', '--out', 'o', '--real-changes', '3'],
     '--real-changes: weight and smooth the real US-101 samples, which only --us101 CSV reads'),
    (train, ['--us101', 'u.csv', '--out', 'o', '--speed-level', '--change-without-speed-level'],
     '--speed-level --change-without-speed-level: the first has every expert read the speed level'),
    (train, ['--us101', 'u.csv', '--out', 'o', '--real-changes', '-1'], '--real-changes -1: give a repeat count'),
    (draw_map, ['--site', 'us101', '--out', 'x.png', '--frame', '100'],
     '--frame: choose the vehicles drawn, which only --ngsim FILE gives'),
    (draw_map, ['--site', 'us101', '--out', 'x.png', '--horizon', '3'], '--horizon: choose the vehicles drawn'),
]


@pytest.mark.parametrize('tool, argv, message', CLASHES, ids=[f'{t.__name__.rsplit(".", 1)[1]}:{" ".join(a[1:])}'
                                                               for t, a, _ in CLASHES])
def test_clash_is_refused_with_the_reason(tool, argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written: x.json, x.png would land here
    with pytest.raises(SystemExit) as exc:
        tool.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert 'usage:' in err  # argparse's error: the usage line, then the reason
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('argv', [
    [NGSIM, '--leaders-from-headway'],
    [NGSIM, '--isolate', '--site', 'us101'],
    [BAG, '--predictions', BAG, '--mode', 'stream', '--recorded-method', 'cv', '--predictions-topic', '/p'],
    [BAG, '--plots', 'out', '--title', 'T'],
    [BAG, '--markdown', 'x.md', '--title', 'T'],
])
def test_evaluate_accepts_the_combinations_it_uses(argv):
    ap = evaluate.build_parser()
    evaluate.refuse_clashes(ap, ap.parse_args(argv))  # no SystemExit


def test_train_and_replay_keep_their_defaults_when_not_named():
    args = train.parse_args(['--replica', 'r', '--out', 'o'])
    assert (args.search_seed, args.search_budget, args.real_weight, args.smooth_frames, args.real_changes) == (
        0, 3600.0, train.REAL_WEIGHT, [], train.REAL_CHANGES)
    assert args.stream_trend is True
    args = train.parse_args(['--us101', 'u.csv', '--out', 'o', '--smooth-frames', '--search', '2',
                             '--search-seed', '4'])
    assert (args.smooth_frames, args.search_seed) == ([], 4)


def test_evaluate_process_refuses_isolate_with_leaders(tmp_path, repo_root):
    env = dict(os.environ, PYTHONPATH=str(repo_root) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    done = subprocess.run([sys.executable, '-m', 'flash_ros.cli.evaluate', str(tmp_path / NGSIM), '--isolate',
                           '--leaders-from-headway'], capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 2, done.stderr
    assert 'evaluate: error: --isolate predicts each vehicle alone' in done.stderr
    assert done.stdout == ''
