"""Per-agent start state from the wire and a short stamped position history: one code path for
the predictor and for training.

Decisions (docs/core.md, "Start state"):
- Speed and heading are the wire's: a stack's predictor takes its tracker's velocity, and the
  NGSIM converter publishes the last-frame difference of the recorded positions, the freshest
  velocity real NGSIM supports. The heading is the direction of the wire velocity; below
  MIN_HEADING_SPEED (direction is noise) the object's yaw.
- What the wire lacks is derived causally from the last HISTORY_LEN samples: the longitudinal
  acceleration from a least-squares quadratic over the last ACCEL_SPAN seconds of positions,
  and the mean speeds over the last 0.5, 1 and 2 s (`mean_speeds`). ACCEL_SPAN was chosen on
  the real US-101 validation vehicles (`benchmarks/select_on_validation.py`, stage `start`).
- Training builds the same (n, HISTORY_LEN) windows from its rows and calls `kinematics`, so
  train and serve share every number (tested on one track through the predictor).
All fits use the actual sample times, so jitter, dropped frames and repeated stamps are handled
(a fit with fewer than 3 distinct times gives zero acceleration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.frame import MEAN_SPEED_WINDOWS
from flash_ros.jit import clip, maximum, njit

#: Samples kept per agent (2 s at 10 Hz plus the current one): the longest mean-speed window.
HISTORY_LEN = 21
#: Span [s] of positions the acceleration is fitted over (see the module docstring).
ACCEL_SPAN = 2.0
#: Fewer samples than this in the span: zero acceleration.
MIN_FIT_POINTS = 5
#: Below this speed [m/s] the velocity direction is noise; the object's yaw is used.
MIN_HEADING_SPEED = 0.5
#: Shortest span [s] of history a mean speed is taken over; with less, the wire speed stands in.
MEAN_SPEED_MIN_SPAN = 0.3
#: Slack [s] on sample ages (stamp jitter).
_AGE_SLACK = 0.05


@dataclass
class StartState:
    """Kinematic start state of n agents (float64)."""

    speed: np.ndarray
    accel: np.ndarray
    yaw: np.ndarray
    mean_speed: np.ndarray  # (n, len(MEAN_SPEED_WINDOWS))


def _rows_now(now, n: int) -> np.ndarray:
    """`now` (a scalar or one time per row) as an (n,) float64 array."""
    now = np.asarray(now, np.float64)
    return np.full(n, float(now)) if now.ndim == 0 else np.ascontiguousarray(now)


def fit_acceleration(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, span: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ax, ay, n_used) of a least-squares quadratic x(t), y(t) over the samples of the last `span` s.

    ht, hx, hy: (n, K) sample times and positions, NaN time = no sample. Rows whose samples
    have fewer than 3 distinct times (a singular fit) get zeros. Compiled: per row, the 3x3 normal
    equations on times relative to `now`, solved by Gaussian elimination with partial pivoting.
    """
    ht, hx, hy = (np.ascontiguousarray(a, np.float64) for a in (ht, hx, hy))
    n = ht.shape[0]
    ax, ay, n_used = np.zeros(n), np.zeros(n), np.zeros(n, np.int64)
    _fit_kernel(ht, hx, hy, _rows_now(now, n), float(span) + _AGE_SLACK, ax, ay, n_used)
    return ax, ay, n_used


@njit
def _fit_kernel(ht, hx, hy, now, span, ax, ay, n_used):
    n, k = ht.shape
    a = np.empty((3, 3))
    b = np.empty((3, 2))
    for i in range(n):
        s0 = s1 = s2 = s3 = s4 = 0.0
        bx0 = bx1 = bx2 = by0 = by1 = by2 = 0.0
        used = 0
        for c in range(k):
            t = ht[i, c]
            if not (np.isfinite(t) and now[i] - t <= span):
                continue
            tau = t - now[i]
            t2 = tau * tau
            used += 1
            s0 += 1.0
            s1 += tau
            s2 += t2
            s3 += t2 * tau
            s4 += t2 * t2
            px, py = hx[i, c], hy[i, c]
            bx0 += px
            bx1 += tau * px
            bx2 += t2 * px
            by0 += py
            by1 += tau * py
            by2 += t2 * py
        n_used[i] = used
        if used < 3:
            continue
        a[0, 0], a[0, 1], a[0, 2] = s0, s1, s2
        a[1, 0], a[1, 1], a[1, 2] = s1, s2, s3
        a[2, 0], a[2, 1], a[2, 2] = s2, s3, s4
        b[0, 0], b[1, 0], b[2, 0] = bx0, bx1, bx2
        b[0, 1], b[1, 1], b[2, 1] = by0, by1, by2
        # LU with partial pivoting (as LAPACK's getrf); det = product of the pivots with the swaps' sign
        det = 1.0
        for col in range(3):
            p = col
            for r in range(col + 1, 3):
                if abs(a[r, col]) > abs(a[p, col]):
                    p = r
            if p != col:
                det = -det
                for c in range(3):
                    a[col, c], a[p, c] = a[p, c], a[col, c]
                for c in range(2):
                    b[col, c], b[p, c] = b[p, c], b[col, c]
            piv = a[col, col]
            det *= piv
            if piv == 0.0:
                break
            for r in range(col + 1, 3):
                f = a[r, col] / piv
                for c in range(col, 3):
                    a[r, c] -= f * a[col, c]
                for c in range(2):
                    b[r, c] -= f * b[col, c]
        scale = max(s0 * s2 * s4, 1e-300)
        if not abs(det) > 1e-9 * scale:  # fewer than 3 distinct times: singular
            continue
        # back substitution; only the quadratic coefficient c2 is needed: x(t) = c0 + c1 t + c2 t^2
        ax[i] = 2.0 * (b[2, 0] / a[2, 2])
        ay[i] = 2.0 * (b[2, 1] / a[2, 2])


def mean_speeds(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, fallback: np.ndarray) -> np.ndarray:
    """(n, W) mean speed over each window of MEAN_SPEED_WINDOWS: displacement from the position `w` s ago.

    The position `w` seconds ago is interpolated between the two samples around it, so a
    jittered or lower frame rate gives what 10 Hz gives; a history shorter than `w` gives
    the mean speed over the span it covers if that is at least MEAN_SPEED_MIN_SPAN, else
    `fallback` (the wire speed). Compiled, one row at a time.
    """
    ht, hx, hy = (np.ascontiguousarray(a, np.float64) for a in (ht, hx, hy))
    n, k = ht.shape
    fallback = np.asarray(fallback, np.float64)
    out = np.repeat(fallback[:, None], len(MEAN_SPEED_WINDOWS), axis=1)
    if n == 0 or k < 2:
        return out
    _mean_speed_kernel(ht, hx, hy, _rows_now(now, n), np.asarray(MEAN_SPEED_WINDOWS, np.float64),
                       MEAN_SPEED_MIN_SPAN, out)
    return out


@njit
def _mean_speed_kernel(ht, hx, hy, now, windows, min_span, out):
    n, k = ht.shape
    for i in range(n):
        oldest = 0
        while oldest < k and not np.isfinite(now[i] - ht[i, oldest]):
            oldest += 1
        if oldest == k:  # no sample at all
            oldest = 0
            span = 0.0
        else:
            span = now[i] - ht[i, oldest]
        px, py = hx[i, k - 1], hy[i, k - 1]
        for c in range(windows.size):
            w = windows[c]
            cnt = 0
            for q in range(k):  # samples at least w old
                age = now[i] - ht[i, q]
                if np.isfinite(age) and age >= w - 1e-6:
                    cnt += 1
            j = oldest + cnt - 1
            if cnt > 0 and j < k - 1:
                a0, a1 = now[i] - ht[i, j], now[i] - ht[i, j + 1]
                f = clip((a0 - w) / maximum(a0 - a1, 1e-9), 0.0, 1.0)
                qx = hx[i, j] + f * (hx[i, j + 1] - hx[i, j])
                qy = hy[i, j] + f * (hy[i, j + 1] - hy[i, j])
                out[i, c] = np.hypot(px - qx, py - qy) / w
            elif cnt == 0 and span >= min_span - 1e-6:
                ox, oy = hx[i, oldest], hy[i, oldest]
                out[i, c] = np.hypot(px - ox, py - oy) / (span if span > 0 else 1.0)


def warm_kernels() -> None:
    """Compile (or load from the cache) the history kernels on a one-agent history."""
    ht = np.full((1, HISTORY_LEN), np.nan)
    ht[0, -5:] = np.arange(5) * 0.1
    hx = np.nan_to_num(ht * 10.0)
    kinematics(ht, hx, np.zeros_like(hx), 0.4, np.ones(1), np.zeros(1), np.zeros(1))
    kinematics(ht, hx, np.zeros_like(hx), np.full(1, 0.4), np.ones(1), np.zeros(1), np.zeros(1))


def kinematics(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, wire_vx: np.ndarray,
               wire_vy: np.ndarray, wire_yaw: np.ndarray, *, accel_span: float | None = None,
               fit: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> StartState:
    """Start state of each agent: wire speed and velocity heading, causal acceleration and mean speeds.

    `ht, hx, hy` (n, K): the agent's samples, oldest first, the last column the current one
    (NaN time = no sample); `now` a scalar or one time per row. `fit`: `fit_acceleration` of these
    histories over the accel span if the caller has it already. See the module docstring.
    """
    wire_vx, wire_vy = np.asarray(wire_vx, np.float64), np.asarray(wire_vy, np.float64)
    speed = np.hypot(wire_vx, wire_vy)
    yaw = np.where(speed >= MIN_HEADING_SPEED, np.arctan2(wire_vy, wire_vx), np.asarray(wire_yaw, np.float64))
    if fit is None:
        fit = fit_acceleration(ht, hx, hy, now, ACCEL_SPAN if accel_span is None else accel_span)
    ax, ay, n_used = fit
    accel = np.where(n_used >= MIN_FIT_POINTS, ax * np.cos(yaw) + ay * np.sin(yaw), 0.0)
    return StartState(speed, np.clip(accel, -20.0, 20.0), yaw, mean_speeds(ht, hx, hy, now, speed))
