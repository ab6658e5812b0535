"""Training samples from NGSIM tracks: targets, behaviour labels, routing, the real subset's leader."""

import numpy as np
import pytest

from flash_ros.data import protocol
from flash_ros.data.leaders import is_leader, read_space_headway, with_leaders
from flash_ros.data.ngsim import DEFAULT_LENGTH_M, read_ngsim
from flash_ros.learning.samples import build_samples
from flash_ros.map.roadmap import RoadMap
from flash_ros.profiles.layout import FRONT_START, expert_index


@pytest.fixture(scope='module')
def replica(shared_ngsim):
    rows = read_ngsim(shared_ngsim / 'replica' / 'sample-i80-0400-0401.txt.gz', site='i80').rows
    return rows, build_samples(rows, RoadMap.for_site('i80'), 'i80', None, follow_stride=10, change_stride=5)


def test_targets_are_distances_to_the_future_positions(replica):
    rows, s = replica
    assert len(s) > 1000
    key = rows['vehicle'].astype(np.int64) * 100000 + rows['frame']
    i0 = np.searchsorted(key, s.vehicle.astype(np.int64) * 100000 + s.frame)
    assert np.all(key[i0] == s.vehicle.astype(np.int64) * 100000 + s.frame)
    for k in range(5):
        ik = np.searchsorted(key, key[i0] + 10 * (k + 1))
        assert np.all(key[ik] == key[i0] + 10 * (k + 1))  # the full 5-s future exists
        want = np.hypot(rows['x'][ik] - rows['x'][i0], rows['y'][ik] - rows['y'][i0])
        np.testing.assert_allclose(s.dist[:, k], want)
    assert np.all(np.diff(s.dist, axis=1) > -0.5)  # monotone up to position noise
    # history of 3 s exists for every sample; strides as asked
    _, found = protocol.lookup(rows, i0, [-protocol.HISTORY])
    assert found.all()
    assert np.all(s.frame[~s.inputs.change] % 10 == 0) and np.all(s.frame[s.inputs.change] % 5 == 0)


def test_change_label_means_a_lane_change_within_4_s(replica):
    rows, s = replica
    key = rows['vehicle'].astype(np.int64) * 100000 + rows['frame']
    i0 = np.searchsorted(key, s.vehicle.astype(np.int64) * 100000 + s.frame)
    at, found = protocol.lookup(rows, i0, np.arange(1, 41))
    changes = (found & (rows['lane'][at] != rows['lane'][i0][:, None])).any(axis=1)
    np.testing.assert_array_equal(s.inputs.change, changes)
    assert 0 < s.inputs.change.sum() < len(s)
    np.testing.assert_array_equal(s.inputs.expert, expert_index(s.inputs.change, s.inputs.n_front,
                                                                s.inputs.n_side))
    assert np.all(s.inputs.n_side[~s.inputs.change] == 0)


def test_real_subset_samples_see_the_reconstructed_leader(shared_ngsim):
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    roadmap = RoadMap.for_site('us101')
    tracks = with_leaders(read_ngsim(path, site='us101'), path, roadmap)
    rows = tracks.rows
    s = build_samples(rows, roadmap, 'us101', None, follow_stride=10, change_stride=10, follow_only=True)
    # follow-lane only, never a leader as a sample, and most samples see a vehicle ahead
    assert len(s) > 5000 and not s.inputs.change.any()
    assert not is_leader(s.vehicle).any()
    assert 0.7 < (s.inputs.n_front >= 1).mean() <= 1.0
    # the front agent's gap is the recorded front-to-front gap less the default leader length (bumper gap)
    gap = read_space_headway(path, rows[~is_leader(rows['vehicle'])])
    real = rows[~is_leader(rows['vehicle'])]
    key = real['vehicle'].astype(np.int64) * 100000 + real['frame']
    at = np.searchsorted(key, s.vehicle.astype(np.int64) * 100000 + s.frame)
    one = s.inputs.n_front == 1
    # (measured along the follower's heading, the gap is along the lane: they differ by the heading's cosine)
    err = np.abs(s.inputs.x[one, FRONT_START + 3] - (gap[at][one] - DEFAULT_LENGTH_M))
    assert np.median(err) < 0.02 and np.quantile(err, 0.95) < 0.1
    np.testing.assert_array_equal(s.inputs.expert, expert_index(s.inputs.change, s.inputs.n_front, s.inputs.n_side))


def test_a_track_too_short_for_a_sample_gives_none(replica):
    rows, _ = replica
    first = rows[rows['vehicle'] == rows['vehicle'][0]][:60]  # 6 s: 3 s of history + 5 s of future do not fit
    s = build_samples(first, RoadMap.for_site('i80'), 'i80', None, split_labels=np.zeros(first.size, np.int8))
    assert len(s) == 0 and s.dist.shape == (0, 5)


def test_smoothed_copies_of_the_real_subset_are_their_own_cached_source(shared_ngsim, tmp_path):
    from flash_ros.learning.samples import samples_of_file
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    raw = samples_of_file(path, leaders=True, follow_stride=50, change_stride=50, cache=tmp_path, site='us101')
    sm = samples_of_file(path, leaders=True, follow_stride=50, change_stride=50, cache=tmp_path, site='us101',
                         smooth=21)
    assert set(raw.source) == {'real:us101_subset_0750am-0805am'}
    assert set(sm.source) == {'real:us101_subset_0750am-0805am:smooth21'}
    assert sorted(p.name.split('_')[-1] for p in tmp_path.iterdir()) == ['leaders.npz', 'smooth21.npz']
    # the same windows, smoother motion: the 1-s distances barely move, the speed gains shrink
    common = np.intersect1d(raw.vehicle.astype(np.int64) * 100000 + raw.frame, sm.vehicle.astype(np.int64) * 100000
                            + sm.frame)
    assert common.size > 0.9 * len(raw)
    assert np.abs(sm.inputs.x[:, 3]).mean() < np.abs(raw.inputs.x[:, 3]).mean()
