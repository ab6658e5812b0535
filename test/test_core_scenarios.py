"""Scenario test on the committed replica samples (simulated, not real NGSIM): at the moment
a vehicle exits, merges or changes lane, its true goal has the highest posterior in >= 70 %
of the events (see flash_ros/scenarios.py for the definitions)."""

import numpy as np
import pytest

from flash_ros.config import PredictorConfig
from flash_ros.data.ngsim import frames, read_ngsim
from flash_ros.evaluation.scenarios import evaluate, manoeuvre_events, summary
from flash_ros.predictor import Predictor

SAMPLES = {'us101': 'replica/sample-us101-0750am-0752am.txt.gz', 'i80': 'replica/sample-i80-0400-0401.txt.gz'}


@pytest.mark.parametrize('site', sorted(SAMPLES))
def test_true_goal_is_most_likely_at_the_manoeuvre(site, shared_ngsim):
    rows = read_ngsim(shared_ngsim / SAMPLES[site], site=site).rows
    events = manoeuvre_events(rows, site)
    kinds = {e.kind for e in events}
    assert 'merge' in kinds and 'change' in kinds
    if site == 'us101':
        assert 'exit' in kinds
    judged = evaluate(Predictor(PredictorConfig(site=site)), rows, site, frames(rows))
    assert len(judged) >= 0.9 * len(events)
    score = summary(judged)
    for kind, (ok, n) in score.items():
        if n >= 5:
            assert ok / n >= 0.7, f'{site} {kind}: true goal most likely in {ok}/{n} events'
    ok, n = score['all']
    assert ok / n >= 0.7
    # the goals are genuinely in competition: some event has another goal above 0.1
    assert any(j.n_goals >= 3 and j.posterior_true < 0.95 for j in judged)


def _track(vehicle, lanes, t0=0.0):
    from flash_ros.data.ngsim import TRACK_DTYPE
    r = np.zeros(len(lanes), TRACK_DTYPE)
    r['vehicle'] = vehicle
    r['frame'] = np.arange(len(lanes)) + 1
    r['t'] = t0 + 0.1 * np.arange(len(lanes))
    r['lane'] = lanes
    return r


def test_events_are_classified_and_layout_transitions_ignored():
    rows = np.concatenate([
        _track(1, [5] * 20 + [6] * 30 + [8] * 30),  # exit: 5 -> 6, then the 6 -> 8 diverge (not an event)
        _track(2, [7] * 20 + [6] * 20 + [5] * 40),  # on-ramp: 7 -> 6 (layout), merge 6 -> 5
        _track(3, [3] * 40 + [2] * 40),  # change
        _track(4, [3] * 75 + [2] * 5),  # a change without 4 s of future: left out
    ])
    ev = manoeuvre_events(rows, 'us101')
    got = [(e.vehicle, e.kind, e.lane_from, e.lane_to, e.frame) for e in ev]
    assert got == [(1, 'exit', 5, 6, 20), (2, 'merge', 6, 5, 40), (3, 'change', 3, 2, 40)]
    i80 = manoeuvre_events(np.concatenate([_track(5, [7] * 30 + [6] * 50)]), 'i80')
    assert [(e.kind, e.lane_from, e.lane_to) for e in i80] == [('merge', 7, 6)]
