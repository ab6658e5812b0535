"""Training samples from NGSIM tracks: targets, behaviour labels, routing, the real subset's leader."""

import numpy as np
import pytest

from flash_ros.data import protocol
from flash_ros.data.ngsim import DEFAULT_LENGTH_M, read_ngsim
from flash_ros.map.roadmap import RoadMap
from flash_ros.profiles.layout import FRONT_START, expert_index
from flash_ros.profiles.samples import LEADER_JUMP, build_samples, leader_from_headway, space_headway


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


def test_real_subset_leader_from_space_headway(shared_ngsim):
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    rows = read_ngsim(path, site='us101').rows
    gap = space_headway(path, rows)
    assert gap.shape == (rows.size,) and np.all(gap >= 0) and (gap > 0).mean() > 0.9
    idx = protocol.windows(rows, None, stride=10)
    block, ok = leader_from_headway(rows, gap, idx, 60.0)
    assert 0.5 < ok.mean() < 1.0
    # valid leaders: bumper gap from the recorded front-to-front gap, a speed like the follower's
    np.testing.assert_allclose(block[ok, 3], gap[idx][ok] - DEFAULT_LENGTH_M, rtol=1e-5)
    assert np.all(gap[idx][ok] <= 60.0)
    speed = rows['speed'][idx][ok]
    assert np.corrcoef(block[ok, 0], speed)[0, 1] > 0.8
    assert np.median(np.abs(block[ok, 0] - speed)) < 2.0
    # a leader change (a jump of the gap) in the 2-s window invalidates the leader
    at, found = protocol.lookup(rows, idx, np.arange(-20, 1))
    jump = found.all(axis=1) & (np.abs(np.diff(gap[at], axis=1)).max(axis=1) >= LEADER_JUMP)
    assert jump.any() and not np.any(ok & jump)
    # real samples: follow-lane only, routed to the 1-front expert exactly where the leader is valid
    s = build_samples(rows, RoadMap.for_site('us101'), 'us101', None, follow_stride=10, change_stride=10,
                      neighbours=False, headway=gap)
    assert not s.inputs.change.any()
    assert set(np.unique(s.inputs.expert)) == {0, 1}
    np.testing.assert_array_equal(s.inputs.expert, s.inputs.n_front)
    assert np.all(s.inputs.x[s.inputs.n_front == 0, FRONT_START:] == 0)
