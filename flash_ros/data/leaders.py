"""Leaders of a partial NGSIM file, reconstructed from each vehicle's Space_Headway.

The real US-101 subset holds 290 of the road's vehicles, but every row records the gap from the
vehicle's front to its real leader's front (`Space_Headway`). Where that leader is not in the
file, `reconstruct_leaders` makes it an object of the frame, as a tracker would have seen it:

- Position: the leader's front is the gap ahead of the follower's front along the follower's
  lane (`RoadMap.frenet` / `point_at`), on the lane's centre line; its centre is half a default
  length behind that, along the lane.
- Segments: one leader lasts while the gap is positive, the follower stays on one lane and the
  gap moves by less than LEADER_JUMP between consecutive frames; a jump is a change of leader
  (a new id). Every field at a frame comes from rows up to it (causal, as the converter's own).
- Velocity: the last-frame difference of the leader's position, i.e. the follower's speed plus
  the gap's rate; at a segment's first frame the follower's velocity (the gap's rate is unknown).
- Size and class: a car of DEFAULT_LENGTH_M x DEFAULT_WIDTH_M (NGSIM's median car).
- Id: the file names no leader (no Preceding column), so a derived id LEADER_ID_BASE +
  follower id * 256 + segment number (mod 256), above every real NGSIM id (tested).
- A leader is not added at a frame where a vehicle of the file already sits there (its front
  within PRESENT_TOL of the reconstructed front, same lane): that real row is the leader.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flash_ros.data.kinematics import ACCEL_FRAMES, causal_slope, segments

FT = 0.3048  #: metres per foot

#: Largest change of the front-to-front gap between frames [m] that is still the same leader.
LEADER_JUMP = 2.0
#: Derived ids start here (NGSIM Vehicle_IDs are below 10,000).
LEADER_ID_BASE = 1 << 24
#: A file vehicle whose front is within this distance [m] of the reconstructed front is the leader.
PRESENT_TOL = 2.0
#: Size of a reconstructed leader [m] (NGSIM's median car, as the reader's default).
DEFAULT_LENGTH_M = 4.6
DEFAULT_WIDTH_M = 1.8


class LeaderError(ValueError):
    """The rows and headways cannot be matched."""


def is_leader(ids) -> np.ndarray:
    """Where an id is a reconstructed leader's (never a real NGSIM vehicle)."""
    return np.asarray(ids, np.int64) >= LEADER_ID_BASE


def follower_of(ids) -> np.ndarray:
    """The follower's id for reconstructed leaders, the id itself for real vehicles."""
    ids = np.asarray(ids, np.int64)
    return np.where(ids >= LEADER_ID_BASE, (ids - LEADER_ID_BASE) // 256, ids)


def read_space_headway(path: Path, rows: np.ndarray) -> np.ndarray:
    """Space_Headway of every row [m] (front-to-front gap to the preceding vehicle, 0 if none).

    Read from the file's own column (the reader does not keep it), matched to `rows` by
    (Vehicle_ID, Frame_ID). Raises LeaderError if the file has no Space_Headway column.
    """
    import gzip

    opener = gzip.open if str(path).endswith('.gz') else open
    with opener(path, 'rt') as fh:
        header = [h.strip() for h in fh.readline().split(',')]
        if 'Space_Headway' not in header:
            raise LeaderError(f'{path}:1: no Space_Headway column: leaders cannot be reconstructed')
        cols = [header.index(c) for c in ('Vehicle_ID', 'Frame_ID', 'Space_Headway')]
        table = np.loadtxt(fh, delimiter=',', usecols=cols, ndmin=2)
    key = table[:, 0].astype(np.int64) * (1 << 32) + table[:, 1].astype(np.int64)
    order = np.argsort(key)
    want = rows['vehicle'].astype(np.int64) * (1 << 32) + rows['frame'].astype(np.int64)
    pos = np.minimum(np.searchsorted(key[order], want), key.size - 1)
    hit = key[order][pos] == want
    if not hit.all():
        raise LeaderError(f'{path}: Space_Headway missing for {int((~hit).sum())} rows')
    return np.maximum(table[order[pos], 2], 0.0) * FT


#: What the metadata and reports say of a file whose leaders were added.
RECONSTRUCTED = 'reconstructed from Space_Headway (flash_ros.data.leaders)'


def with_leaders(tracks, path: Path, roadmap):
    """`tracks` (a reader's Tracks) with the reconstructed leaders merged into its rows, sorted as the reader's."""
    import dataclasses

    leaders = reconstruct_leaders(tracks.rows, read_space_headway(path, tracks.rows), roadmap)
    rows = np.concatenate([tracks.rows, leaders])
    rows = rows[np.lexsort((rows['frame'], rows['vehicle'], rows['period']))]
    return dataclasses.replace(tracks, rows=rows, leaders=RECONSTRUCTED)


def reconstruct_leaders(rows: np.ndarray, headway: np.ndarray, roadmap) -> np.ndarray:
    """Leader rows (the rows' dtype, sorted like a reader's output) for the vehicles of `rows`.

    `rows`: a reader's TRACK_DTYPE rows sorted by (period, vehicle, frame); `headway`: the
    Space_Headway of every row [m] (0 = no leader). The result carries `vehicle` = the derived
    leader id and `lane` = the follower's lane number.
    """
    if headway.shape != rows.shape:
        raise LeaderError(f'reconstruct_leaders: {headway.size} headways for {rows.size} rows')
    n = rows.size
    if n == 0:
        return rows[:0].copy()
    yaw = rows['yaw'].astype(np.float64)
    half = 0.5 * rows['length'].astype(np.float64)
    fx = rows['x'] + half * np.cos(yaw)
    fy = rows['y'] + half * np.sin(yaw)
    lane = np.asarray(roadmap.lane_at(fx, fy, yaw), dtype=np.int64)
    ok = (headway > 0) & (lane >= 0)
    s = np.zeros(n)
    if ok.any():
        s[ok] = roadmap.frenet(lane[ok], fx[ok], fy[ok])[0]
    # leader segments: a new one where the track breaks, the gap jumps, the lane changes or a gap is missing
    start, length = segments(rows)
    first = np.zeros(n, bool)
    first[start] = True
    prev_ok = np.r_[False, ok[:-1]] & ~first
    same = prev_ok & ok & (np.abs(np.diff(headway, prepend=headway[0])) < LEADER_JUMP) \
        & (lane == np.r_[-1, lane[:-1]])
    new_seg = ok & ~same
    seg_id = np.cumsum(new_seg) - 1  # index of the leader segment of each ok row
    # segment number within the follower's track (for the id)
    track_of = np.repeat(np.arange(start.size), length)
    first_seg_of_track = np.full(start.size, np.iinfo(np.int64).max)
    np.minimum.at(first_seg_of_track, track_of[new_seg], np.arange(int(new_seg.sum())))
    number = seg_id - first_seg_of_track[track_of]

    idx = np.flatnonzero(ok)
    out = np.zeros(idx.size, rows.dtype)
    for k in ('period', 'frame', 't', 'cls'):
        out[k] = rows[k][idx]
    out['cls'] = 2  # ObjectClass.CAR
    out['vehicle'] = LEADER_ID_BASE + rows['vehicle'][idx].astype(np.int64) * 256 + number[idx] % 256
    out['length'] = DEFAULT_LENGTH_M
    out['width'] = DEFAULT_WIDTH_M
    out['lane'] = rows['lane'][idx]
    front, hdg = roadmap.point_at(lane[idx], s[idx] + headway[idx])
    out['yaw'] = hdg
    out['x'] = front[:, 0] - 0.5 * DEFAULT_LENGTH_M * np.cos(hdg)
    out['y'] = front[:, 1] - 0.5 * DEFAULT_LENGTH_M * np.sin(hdg)
    # velocity: last-frame difference inside a segment, the follower's at its first frame
    seg_first = new_seg[idx]
    dt = np.diff(out['t'], prepend=out['t'][0])
    cont = ~seg_first & (dt > 0)
    inv = np.where(cont, 1.0 / np.where(cont, dt, 1.0), 0.0)
    out['vx'] = np.where(cont, np.diff(out['x'], prepend=out['x'][0]) * inv, rows['vx'][idx])
    out['vy'] = np.where(cont, np.diff(out['y'], prepend=out['y'][0]) * inv, rows['vy'][idx])
    out['speed'] = np.hypot(out['vx'], out['vy'])
    seg_starts = np.flatnonzero(seg_first)
    out['accel'] = causal_slope(out['speed'], out['t'], seg_starts, np.diff(np.r_[seg_starts, out.size]), ACCEL_FRAMES)
    keep = ~_present(rows, out)
    out = out[keep]
    return out[np.lexsort((out['frame'], out['vehicle'], out['period']))]


def _present(rows: np.ndarray, leaders: np.ndarray) -> np.ndarray:
    """Leader rows at which a vehicle of the file sits at the reconstructed front (same frame, same lane)."""
    if leaders.size == 0:
        return np.zeros(0, bool)
    half = 0.5 * rows['length'].astype(np.float64)
    fx = rows['x'] + half * np.cos(rows['yaw'])
    lfx = leaders['x'] + 0.5 * DEFAULT_LENGTH_M * np.cos(leaders['yaw'])
    key_r = rows['period'].astype(np.int64) * (1 << 32) + rows['frame']
    key_l = leaders['period'].astype(np.int64) * (1 << 32) + leaders['frame']
    order = np.argsort(key_r, kind='stable')
    kr = key_r[order]
    lo, hi = np.searchsorted(kr, key_l, 'left'), np.searchsorted(kr, key_l, 'right')
    found = np.zeros(leaders.size, bool)
    width = int((hi - lo).max()) if leaders.size else 0
    for j in range(width):  # vehicles per frame in a partial file: a few dozen at most
        has = lo + j < hi
        r = order[np.minimum(lo + j, kr.size - 1)]
        near = has & (np.abs(fx[r] - lfx) < PRESENT_TOL) & (np.abs(rows['y'][r] - leaders['y']) < 1.5)
        found |= near
    return found
