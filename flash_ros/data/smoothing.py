"""Kinematics of NGSIM tracks from noisy positions: centred Savitzky-Golay filters per track segment.

Why: NGSIM's own v_Vel / v_Acc are noisy (real files) or clipped, and the replica adds 0.3 ft of
iid noise to every position, so a one-frame finite difference has about 1.3 m/s of noise. A
local quadratic least-squares fit (Savitzky-Golay) over a centred window gives zero-lag
derivatives with a known noise gain, is exact on quadratics, and is vectorised over all rows:
one convolution per signal plus one matrix product for every segment end. The filters are
non-causal (they use future samples): right for a data set's derived columns, not for online
tracking (the node and the profile features use their own causal fits). See docs/data.md.
"""

from __future__ import annotations

import numpy as np

FRAME_DT = 0.1  #: NGSIM frame period [s]

#: Smoothing: half-widths (frames) and polynomial order of the Savitzky-Golay filters.
VEL_HALF = 5  #: 1.1 s window for velocity / heading
ACC_HALF = 10  #: 2.1 s window for acceleration
SG_ORDER = 2
SLOW_HALF = 20  #: 4.1 s window for the heading of slow vehicles
#: Above this speed [m/s] the heading is the direction of the 1.1-s velocity.
HEADING_FAST_SPEED = 2.0
#: Below this speed of the 4.1-s velocity [m/s] the vehicle is taken as stopped: the heading is held.
HEADING_MIN_SPEED = 0.3
#: |yaw| limit [rad] (20 deg). NGSIM's local frame is road-aligned (straight parallel lanes, map +x
#: = direction of travel), and a freeway vehicle's body stays within a few degrees of it, ramps (6 deg)
#: and lane changes included. Crawling vehicles can still *move* at larger angles: SUMO (the replica)
#: moves a lane-changing car sideways at ~1 m/s whatever its forward speed, and real position noise
#: dominates at low speed. Unclipped, such a direction would swing the front->centre offset (half a
#: length) across lanes; clipped, the centre error stays below L/2 (sin(true) - sin(20 deg)).
MAX_YAW = 0.35


def _sg_matrix(w: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """(w, w) Savitzky-Golay matrix: row p = weights giving the `deriv`-th derivative at sample p."""
    deg = min(order, w - 1)
    if deriv > deg:
        return np.zeros((w, w))
    pos = np.arange(w, dtype=np.float64) - (w - 1) / 2
    vander = pos[:, None] ** np.arange(deg + 1)[None, :]
    pinv = np.linalg.pinv(vander)  # (deg+1, w): coefficients from samples
    # d^k/dt^k of sum c_j s^j at s = pos[p]
    j = np.arange(deg + 1)
    fact = np.ones(deg + 1)
    for _ in range(deriv):
        fact = fact * np.maximum(j - _, 0)
    powers = np.maximum(j - deriv, 0)
    evalm = np.where(j[None, :] >= deriv, fact[None, :] * pos[:, None] ** powers[None, :], 0.0)
    return evalm @ pinv / dt ** deriv


def smooth(values: np.ndarray, seg_start: np.ndarray, seg_len: np.ndarray, half: int, deriv: int,
           order: int = SG_ORDER, dt: float = FRAME_DT) -> np.ndarray:
    """Centred Savitzky-Golay value or derivative of every contiguous segment, vectorised.

    Inside a segment the centred window of 2*half+1 samples is used (zero lag); the first and
    last `half` samples use the polynomial fitted on the segment's first / last window, and a
    segment shorter than the window is fitted whole with a lower degree if needed. Segments
    never mix: a frame gap or a new vehicle starts a new one.
    """
    w = 2 * half + 1
    mat = _sg_matrix(w, order, deriv, dt)
    long_ = seg_len >= w
    if long_.any():
        out = np.convolve(values, mat[half][::-1], mode='same')
    else:
        out = np.empty_like(values, dtype=np.float64)
    if long_.any():
        s, ln = seg_start[long_], seg_len[long_]
        idx = s[:, None] + np.arange(w)[None, :]  # first windows
        out[s[:, None] + np.arange(half)[None, :]] = values[idx] @ mat[:half].T
        e = s + ln - w
        idx = e[:, None] + np.arange(w)[None, :]
        out[e[:, None] + np.arange(half + 1, w)[None, :]] = values[idx] @ mat[half + 1:].T
    for n in np.unique(seg_len[~long_]):  # at most w-1 distinct short lengths
        s = seg_start[seg_len == n]
        idx = s[:, None] + np.arange(n)[None, :]
        out[idx] = values[idx] @ _sg_matrix(int(n), order, deriv, dt).T
    return out


def segments(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of every run of consecutive frames of one (period, vehicle)."""
    n = rows.size
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    brk = np.r_[True, (rows['period'][1:] != rows['period'][:-1]) | (rows['vehicle'][1:] != rows['vehicle'][:-1])
                | (rows['frame'][1:] - rows['frame'][:-1] != 1)]
    start = np.flatnonzero(brk)
    return start, np.diff(np.r_[start, n])


def _hold_heading(yaw: np.ndarray, valid: np.ndarray, seg_start: np.ndarray, seg_len: np.ndarray) -> np.ndarray:
    """Replace unreliable headings (slow vehicles) by the last reliable one of the segment, else the next one."""
    n = yaw.size
    seg_of = np.repeat(np.arange(seg_start.size), seg_len)
    first = seg_start[seg_of]
    idx = np.arange(n)
    fwd = np.maximum.accumulate(np.where(valid, idx, -1))
    bwd = np.minimum.accumulate(np.where(valid, idx, n)[::-1])[::-1]
    last = first + seg_len[seg_of] - 1
    use = np.where(fwd >= first, fwd, np.where(bwd <= last, bwd, -1))
    return np.where(use >= 0, yaw[np.maximum(use, 0)], 0.0)


def heading(vx: np.ndarray, vy: np.ndarray, lx: np.ndarray, ly: np.ndarray, start: np.ndarray,
            length: np.ndarray) -> np.ndarray:
    """Heading [rad] from the short-window velocity (vx, vy) where it is fast enough to trust,
    else from the long-window velocity (lx, ly), else the last (or next) trusted heading.

    Why: with 0.3 ft position noise the 1.1-s velocity has about 0.09 m/s of noise per axis,
    so its direction is off by tens of degrees below about 1-2 m/s (stop-and-go). The 4.1-s
    window has about 0.012 m/s, good down to HEADING_MIN_SPEED; below that (stopped) the
    heading is held, which is what a parked car does. The result is clipped to +-MAX_YAW.
    """
    fast = np.hypot(vx, vy) >= HEADING_FAST_SPEED
    slow_ok = np.hypot(lx, ly) >= HEADING_MIN_SPEED
    raw = np.clip(np.where(fast, np.arctan2(vy, vx), np.arctan2(ly, lx)), -MAX_YAW, MAX_YAW)
    return _hold_heading(raw, fast | slow_ok, start, length)


def derive_kinematics(rows: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> None:
    """Fill yaw, vx, vy, speed, accel and the centre x, y of `rows` from the measured front centre (fx, fy).

    Results go into `rows` one by one so that at most a few full-length temporaries exist
    at a time (peak memory on 1.5 M-row files).
    """
    start, length = segments(rows)
    rows['vx'] = smooth(fx, start, length, VEL_HALF, 1)
    rows['vy'] = smooth(fy, start, length, VEL_HALF, 1)
    vx, vy = rows['vx'], rows['vy']
    rows['speed'] = np.hypot(vx, vy)
    rows['yaw'] = heading(vx, vy, smooth(fx, start, length, SLOW_HALF, 1), smooth(fy, start, length, SLOW_HALF, 1),
                          start, length)
    c = np.cos(rows['yaw'])
    rows['accel'] = smooth(fx, start, length, ACC_HALF, 2) * c
    rows['x'] = fx - 0.5 * rows['length'] * c
    del c
    s = np.sin(rows['yaw'])
    rows['accel'] += smooth(fy, start, length, ACC_HALF, 2) * s
    rows['y'] = fy - 0.5 * rows['length'] * s
