"""`--targets ego` on the real US-101 ego scenes; leaders are context, never scored."""

import numpy as np
import pytest

from flash_ros.data.leaders import is_leader
from flash_ros.evaluation import evaluator as E


def test_targets_ego_scores_only_the_ego_and_says_the_data_was_smoothed(shared_ngsim):
    (scene,) = E.scenes_from_ngsim(shared_ngsim / 'us101' / 'ego_scenes' / 'us101_ego_scene_9.csv.gz')
    assert scene.egos.tolist() == [9]
    assert any('smoothed at the source' in n for n in scene.notes)
    every = E.scene_windows(scene, None, 1)
    ego = E.scene_windows(scene, None, 1, targets='ego')
    assert 300 < ego.vehicle.size < every.vehicle.size
    assert set(ego.vehicle.tolist()) == {9}
    # every vehicle is still in the frames the predictor sees
    assert len(np.unique(np.concatenate([f.objects['id'] for f in scene.frames]))) == 14
    (i80,) = E.scenes_from_ngsim(shared_ngsim / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz')
    with pytest.raises(E.EvaluationError, match='ego vehicles'):
        E.scene_windows(i80, None, 1, targets='ego')
    with pytest.raises(E.EvaluationError, match='targets'):
        E.scene_windows(i80, None, 1, targets='nobody')


def test_leaders_are_in_the_frames_but_not_in_the_truth(shared_ngsim):
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    (plain,) = E.scenes_from_ngsim(path)
    (led,) = E.scenes_from_ngsim(path, leaders=True)
    ids = np.unique(np.concatenate([f.objects['id'] for f in led.frames]))
    assert is_leader(ids).sum() > 1000
    assert not is_leader(led.rows['vehicle']).any()
    np.testing.assert_array_equal(plain.rows, led.rows)  # the same truth, the same split
    np.testing.assert_array_equal(plain.split, led.split)
    assert any('Space_Headway' in n for n in led.notes)
