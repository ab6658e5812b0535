"""Causal bags: every message at stamp t is computable from the rows up to t (prefix invariance).

A file cut at frame k and the whole file are converted; the /objects messages up to k must be
byte-identical. Run on the real subsets (the US-101 subset, also with its reconstructed leaders;
the I-80 scene; an ego scene) and on a replica sample (simulated).
"""

import gzip

import numpy as np
import pytest

from flash_ros.cli.ngsim_to_bag import convert
from flash_ros.data.leaders import LEADER_ID_BASE, is_leader, read_space_headway, reconstruct_leaders
from flash_ros.data.ngsim import read_ngsim
from flash_ros.map.roadmap import RoadMap
from flash_ros.ros import bag as bagio

CASES = {
    'us101 subset (real)': ('us101/us101_subset_0750am-0805am.csv.gz', 'us101', False, 2400),
    'us101 subset + leaders (real)': ('us101/us101_subset_0750am-0805am.csv.gz', 'us101', True, 2400),
    'i80 scene (real)': ('i80/i80_0400-0415_scene_200veh_10s.csv.gz', 'i80', False, 130),
    'us101 ego scene 9 (real)': ('us101/ego_scenes/us101_ego_scene_9.csv.gz', 'us101', False, 250),
    'replica sample (simulated)': ('replica/sample-us101-0750am-0752am.txt.gz', 'us101', False, None),
}


def _cut(src, dst, k):
    """Copy an NGSIM file keeping the header and the rows with Frame_ID <= k (CSV or raw text)."""
    with gzip.open(src, 'rt') as fh:
        lines = fh.read().splitlines()
    header = lines[0] if 'Vehicle_ID' in lines[0] else None
    body = lines[1:] if header else lines
    col = header.split(',').index('Frame_ID') if header else 1
    sep = ',' if header else None
    kept = [ln for ln in body if int(float(ln.split(sep)[col])) <= k]
    with gzip.open(dst, 'wt') as fh:
        fh.write('\n'.join(([header] if header else []) + kept) + '\n')
    return len(kept)


def _objects(bag):
    return [(m.timestamp, m.data) for m in bagio.read_raw(bag, ['/objects'])]


@pytest.mark.parametrize('case', list(CASES))
def test_converted_messages_do_not_depend_on_later_rows(shared_ngsim, tmp_path, case):
    rel, site, leaders, k = CASES[case]
    src = shared_ngsim / rel
    if k is None:  # the replica sample: cut in the middle of its frames
        frames_ = read_ngsim(src, site=site).rows['frame']
        k = int((frames_.min() + frames_.max()) // 2)
    cut = tmp_path / ('cut' + ''.join(src.suffixes))
    assert _cut(src, cut, k) > 100
    opts = dict(site=site, progress=False, leaders_from_headway=leaders, log=lambda _m: None)
    convert([src], tmp_path / 'whole', **opts)
    convert([cut], tmp_path / 'part', **opts)
    whole, part = _objects(tmp_path / 'whole'), _objects(tmp_path / 'part')
    assert 10 < len(part) < len(whole)
    assert part == whole[:len(part)]


def test_reconstructed_leaders_follow_the_gap_and_never_collide(shared_ngsim):
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    roadmap = RoadMap.for_site('us101')
    rows = read_ngsim(path, site='us101').rows
    gap = read_space_headway(path, rows)
    lead = reconstruct_leaders(rows, gap, roadmap)
    assert lead.size > 0.5 * rows.size and is_leader(lead['vehicle']).all() and not is_leader(rows['vehicle']).any()
    assert lead['vehicle'].min() >= LEADER_ID_BASE > rows['vehicle'].max()
    # each leader row sits `gap` ahead of its follower's front along the (straight) lane, front to front
    follower = (lead['vehicle'].astype(np.int64) - LEADER_ID_BASE) // 256
    key = rows['vehicle'].astype(np.int64) * 100000 + rows['frame']
    at = np.searchsorted(key, follower * 100000 + lead['frame'])
    assert np.all(key[at] == follower * 100000 + lead['frame'])
    f_front = rows['x'][at] + 0.5 * rows['length'][at] * np.cos(rows['yaw'][at])
    l_front = lead['x'] + 0.5 * lead['length'] * np.cos(lead['yaw'])
    np.testing.assert_allclose(l_front - f_front, gap[at], atol=0.05)
    # its speed is the follower's plus the gap's rate (inside a leader segment; the leader moves along the lane,
    # the follower's front partly across it: up to 0.1 m/s apart)
    same = (np.diff(lead['vehicle']) == 0) & (np.diff(lead['frame']) == 1)
    i = np.flatnonzero(same) + 1
    rate = (gap[at][i] - gap[at][i - 1]) / 0.1
    f_speed = (f_front[i] - f_front[i - 1]) / 0.1
    np.testing.assert_allclose(lead['vx'][i], f_speed + rate, atol=0.1)
    # a jump of the gap is a new leader (a new id)
    jump = np.flatnonzero(np.abs(np.diff(gap)) > 5.0)
    jump = jump[(rows['vehicle'][jump] == rows['vehicle'][jump + 1]) & (gap[jump] > 0) & (gap[jump + 1] > 0)]
    assert jump.size > 10
    for j in jump[:20]:
        ids = [lead['vehicle'][(follower == rows['vehicle'][j]) & (lead['frame'] == rows['frame'][j + d])]
               for d in (0, 1)]
        if ids[0].size and ids[1].size:
            assert ids[0][0] != ids[1][0]


def test_leaders_are_in_the_bag_metadata_and_never_scored(shared_ngsim, tmp_path):
    from flash_ros.evaluation.evaluator import scene_from_bag
    path = shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
    out = tmp_path / 'lead'
    meta = convert([path], out, site='us101', split='test', progress=False, leaders_from_headway=True,
                   log=lambda _m: None)
    assert 'Space_Headway' in meta['leaders']
    assert all(not is_leader(int(v)) for v in meta['split'])
    ids = np.unique(np.concatenate([f.objects['id'] for f in bagio.read_frames(out)]))
    assert is_leader(ids).any() and (~is_leader(ids)).any()
    scene = scene_from_bag(out)
    assert not is_leader(scene.rows['vehicle']).any()
    assert any('Space_Headway' in n for n in scene.notes)
