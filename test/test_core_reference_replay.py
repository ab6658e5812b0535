"""The predictions equal the recorded reference replay (test/data/reference_replay.npz) within 1e-6 m.

The guard of every speed change: the real NGSIM I-80 scene (bags/i80_real_scene) and the simulated
replica US-101 sample, replayed through `Predictor.step`; posteriors within 1e-9, positions and
covariances within 1e-6 (m, m^2), pair keys and most likely goals exactly. Recorded by
benchmarks/record_reference_replay.py with the shipped expert weights.
"""

import sys

import numpy as np
import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / 'benchmarks'))
import record_reference_replay as ref_replay  # noqa: E402


@pytest.fixture(scope='module')
def reference():
    return np.load(ref_replay.OUT)


@pytest.fixture(scope='module')
def replayed(reference, shared_ngsim):
    if str(reference['models_sha256']) != ref_replay.models_hash():
        pytest.fail('the shipped expert weights (flash_ros/models) changed since the reference replay was recorded '
                    f'(at {reference["commit"]}): the predictions are expected to differ. If the new weights are '
                    'intended, re-record with `python benchmarks/record_reference_replay.py` and commit the npz.')
    return ref_replay.record(shared_ngsim)


def test_predictions_equal_the_reference_replay(reference, replayed):
    bad = ref_replay.compare(reference, replayed)
    assert not bad, 'predictions differ from the reference replay:\n' + '\n'.join(bad)


def test_the_comparison_sees_a_micrometre(reference, replayed):
    """The check is not blind: 2e-6 m on one position, or one goal id changed, is reported."""
    moved = dict(replayed)
    x = moved['i80/full100/x'].copy()
    x[3, 7] += 2e-6
    moved['i80/full100/x'] = x
    goal = moved['us101/ml_goal'].copy()
    goal[0] ^= 1
    moved['us101/ml_goal'] = goal
    bad = ref_replay.compare(reference, moved)
    assert any(b.startswith('i80/full100/x') for b in bad) and any(b.startswith('us101/ml_goal') for b in bad)
    assert len(bad) == 2
