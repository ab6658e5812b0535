"""`isolate=True` (batched, neighbour counts 0) equals `isolate='exact'` (one run per vehicle alone).

Real US-101 subset, a few test vehicles over 8 s, protocol mode: the fast path the evaluator
uses for the subset must give the numbers of predicting each vehicle truly alone.
"""

import copy

import numpy as np
import pytest

from flash_ros.config import PredictorConfig
from flash_ros.evaluation import evaluator as E
from flash_ros.frame import Frame


@pytest.fixture(scope='module')
def small_scene(shared_ngsim):
    scene = E.scenes_from_ngsim(shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz', site='us101')[0]
    test_ids = np.unique(scene.rows['vehicle'][scene.split == 2])
    # six test vehicles that overlap in time (so the batched run really holds several at once)
    rows = scene.rows
    first = {v: rows['frame'][rows['vehicle'] == v].min() for v in test_ids}
    ids = sorted(test_ids, key=lambda v: first[v])[:6]
    f0 = max(first[v] for v in ids)
    keep_frames = (scene.frame_no >= f0) & (scene.frame_no < f0 + 80)
    frames = [Frame(f.stamp, f.objects[np.isin(f.objects['id'], ids)]) for f, k in zip(scene.frames, keep_frames,
                                                                                        strict=True) if k]
    frames = [f for f in frames if f.objects.size]
    return E.scene_from_frames(frames, name='us101-6', site='us101', data='real NGSIM',
                               split_of_vehicle={int(v): 'test' for v in ids}, lanes=None)


def test_batched_isolation_equals_exact(small_scene):
    cfg = PredictorConfig(site='us101')
    assert len({int(v) for f in small_scene.frames for v in f.objects['id']}) >= 4
    fast = E.evaluate_scenes([small_scene], methods=['flash'], cfg=cfg, mode='protocol', split='test', stride=10,
                             isolate=True, progress=False)
    c = copy.deepcopy(cfg)
    c.features.max_front = c.features.max_side = 0  # irrelevant when alone; keeps the configs identical
    exact = E.evaluate_scenes([small_scene], methods=['flash'], factory=E.default_factory(c), mode='protocol',
                              split='test', stride=10, isolate='exact', progress=False)
    a, b = fast.scores['flash'], exact.scores['flash']
    # a run whose predictor step raised is dropped (reported as step_errors); compare the rest
    both = a.found & b.found
    assert both.sum() > 10
    assert b.found.sum() + 31 * exact.timings['flash'].errors >= a.found.sum()
    assert np.allclose(a.ml[both], b.ml[both], atol=1e-4, equal_nan=True)
    assert np.allclose(a.nll[both], b.nll[both], atol=1e-3, equal_nan=True)
