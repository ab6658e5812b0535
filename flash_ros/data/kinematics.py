"""Kinematics of NGSIM tracks as a live tracker would publish them: causal, from recorded positions.

Why causal: a bag stands for what a tracker had published at each stamp, so every field of a
row at time t is computed from rows up to t (prefix invariance, tested). Why so fresh: real
NGSIM positions are smooth from frame to frame (and the replica's noise is fitted to them), so
the last-frame difference is the best velocity the data support; longer windows only add lag
(real US-101 test vehicles, constant velocity at 5 s: 0.1 s 7.62 m, 0.2 s 7.71, 0.5 s 7.97,
1 s 8.41). The heading, which moves NGSIM's front centre half a length back to the vehicle
centre, is the direction of the front's displacement over the last `YAW_FRAMES` frames
(chosen on the real US-101 validation vehicles, docs/data.md), held when the vehicle crawls.

Definitions per contiguous track segment (`segments`), row i, previous row i-1:
- yaw: atan2 of the front displacement from row max(first, i - YAW_FRAMES) to i, if that
  displacement is at least HEADING_MIN_SPEED per second; else the last such yaw of the
  segment; 0 (along the road, NGSIM's local frame is road-aligned) before the first one.
  Clipped to +-MAX_YAW.
- x, y: the recorded front centre moved L/2 back along yaw (the vehicle centre).
- vx, vy: (centre_i - centre_{i-1}) / (t_i - t_{i-1}); 0 at a segment's first row (unknown).
- speed = |(vx, vy)|; accel: least-squares slope of the speed over the last ACCEL_FRAMES
  rows (0 with fewer than 3). The predictor derives its own from its history; this column
  is for tables and tools.
"""

from __future__ import annotations

import numpy as np

FRAME_DT = 0.1  #: NGSIM frame period [s]

#: Frames of front displacement the heading is taken over (1 s), see the module docstring.
YAW_FRAMES = 10
#: Below this mean speed over the heading window [m/s] the heading is held (the vehicle crawls).
HEADING_MIN_SPEED = 2.0
#: |yaw| limit [rad] (20 deg). NGSIM's local frame is road-aligned (straight parallel lanes, map +x
#: = direction of travel), and a freeway vehicle's body stays within a few degrees of it, ramps (6 deg)
#: and lane changes included. Crawling vehicles can still *move* at larger angles (SUMO moves a
#: lane-changing car sideways whatever its forward speed; real position noise dominates at low speed).
#: Clipped, the front -> centre offset (half a length) cannot swing across lanes.
MAX_YAW = 0.35
#: Rows of the acceleration column's speed slope (1 s).
ACCEL_FRAMES = 10


def segments(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of every run of consecutive frames of one (period, vehicle)."""
    n = rows.size
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    brk = np.r_[True, (rows['period'][1:] != rows['period'][:-1]) | (rows['vehicle'][1:] != rows['vehicle'][:-1])
                | (rows['frame'][1:] - rows['frame'][:-1] != 1)]
    start = np.flatnonzero(brk)
    return start, np.diff(np.r_[start, n])


def hold_last(values: np.ndarray, valid: np.ndarray, seg_start: np.ndarray, seg_len: np.ndarray,
              default: float = 0.0) -> np.ndarray:
    """Each row's value if valid, else the last valid value of its segment before it, else `default` (causal)."""
    n = values.size
    idx = np.arange(n)
    first = np.repeat(seg_start, seg_len)
    last_valid = np.maximum.accumulate(np.where(valid, idx, -1))
    return np.where(last_valid >= first, values[np.maximum(last_valid, 0)], default)


def _back(seg_start: np.ndarray, seg_len: np.ndarray, k: int) -> np.ndarray:
    """Row index k rows earlier in the same segment (the segment's first row where there are fewer)."""
    idx = np.arange(int(seg_len.sum()))
    return np.maximum(idx - k, np.repeat(seg_start, seg_len))


def causal_heading(fx: np.ndarray, fy: np.ndarray, t: np.ndarray, seg_start: np.ndarray, seg_len: np.ndarray,
                   *, frames: int | None = None) -> np.ndarray:
    """Heading [rad] of the front displacement over the last `frames` rows (YAW_FRAMES), held while crawling."""
    b = _back(seg_start, seg_len, YAW_FRAMES if frames is None else frames)
    dx, dy = fx - fx[b], fy - fy[b]
    dt = t - t[b]
    moving = (dt > 0) & (np.hypot(dx, dy) >= HEADING_MIN_SPEED * np.where(dt > 0, dt, 1.0))
    raw = np.clip(np.arctan2(dy, dx), -MAX_YAW, MAX_YAW)
    return hold_last(raw, moving, seg_start, seg_len)


def causal_slope(v: np.ndarray, t: np.ndarray, seg_start: np.ndarray, seg_len: np.ndarray, frames: int
                 ) -> np.ndarray:
    """Least-squares slope of v(t) over each row and up to `frames` rows before it, never the segment's first
    row (0 with fewer than 3 rows)."""
    n = v.size
    first = np.repeat(seg_start, seg_len)
    count = np.minimum(np.arange(n) - first, frames + 1)  # the first row's speed is unknown (0)
    out = np.zeros(n)
    for c in range(3, frames + 2):
        sel = np.flatnonzero(count == c)
        if sel.size == 0:
            continue
        win = sel[:, None] - np.arange(c)[None, ::-1]
        tt = t[win] - t[sel][:, None]
        vv = v[win]
        tm, vm = tt.mean(axis=1, keepdims=True), vv.mean(axis=1, keepdims=True)
        den = ((tt - tm) ** 2).sum(axis=1)
        out[sel] = np.where(den > 0, ((tt - tm) * (vv - vm)).sum(axis=1) / np.where(den > 0, den, 1.0), 0.0)
    return out


def derive_kinematics(rows: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> None:
    """Fill yaw, the centre x, y, vx, vy, speed and accel of `rows` from the recorded front centre (fx, fy).

    Causal: row i uses rows up to i of its segment only (see the module docstring).
    """
    start, length = segments(rows)
    t = rows['t'].astype(np.float64)
    rows['yaw'] = causal_heading(fx, fy, t, start, length)
    half = 0.5 * rows['length'].astype(np.float64)
    rows['x'] = fx - half * np.cos(rows['yaw'])
    rows['y'] = fy - half * np.sin(rows['yaw'])
    prev = _back(start, length, 1)
    dt = t - t[prev]
    ok = dt > 0
    inv = np.where(ok, 1.0 / np.where(ok, dt, 1.0), 0.0)
    rows['vx'] = (rows['x'] - rows['x'][prev]) * inv
    rows['vy'] = (rows['y'] - rows['y'][prev]) * inv
    rows['speed'] = np.hypot(rows['vx'], rows['vy'])
    rows['accel'] = causal_slope(rows['speed'], t, start, length, ACCEL_FRAMES)


def smoothed_positions(rows: np.ndarray, frames: int) -> np.ndarray:
    """A copy of `rows` whose recorded positions are smoothed with a centred moving average of `frames` rows.

    NOT causal, on purpose: it re-creates recordings that were smoothed at the source (the real I-80
    scene: a 7-frame moving average; the real US-101 ego scenes: about +-1 s) for training only, so
    that the experts learn from real motion as raw detections and as a smoothing source or tracker
    show it (docs/profiles.md, "Decisions"). The front centre (the recorded point) is averaged per
    segment; near a segment's ends the window shrinks symmetrically (to the rows there are on both
    sides), so that motion at constant velocity stays exactly as recorded. Yaw, centre, velocity and
    acceleration are then derived from it as the reader does (`derive_kinematics`).
    """
    if frames < 1 or frames % 2 == 0:
        raise ValueError(f'smoothed_positions: frames must be odd and >= 1, got {frames}')
    out = rows.copy()
    half_len = 0.5 * rows['length'].astype(np.float64)
    fx = rows['x'] + half_len * np.cos(rows['yaw'])
    fy = rows['y'] + half_len * np.sin(rows['yaw'])
    start, length = segments(rows)
    seg = np.repeat(np.arange(start.size), length)
    i = np.arange(rows.size)
    pos = i - start[seg]
    hw = np.minimum(frames // 2, np.minimum(pos, length[seg] - 1 - pos))  # half-window of each row
    for v in (fx, fy):
        c = np.r_[0.0, np.cumsum(v)]
        v[:] = (c[i + hw + 1] - c[i - hw]) / (2 * hw + 1)
    derive_kinematics(out, fx, fy)
    return out
