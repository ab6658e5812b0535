"""Scenario test on the committed replica samples (simulated, not real NGSIM): at the moment
a vehicle exits, merges or changes lane, its true goal has the highest posterior in >= 70 %
of the events (see flash_ros/scenarios.py for the definitions)."""

import pytest

from flash_ros.config import PredictorConfig
from flash_ros.ngsim import frames, read_ngsim
from flash_ros.predictor import Predictor
from flash_ros.scenarios import evaluate, manoeuvre_events, summary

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
