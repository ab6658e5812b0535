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
  the real US-101 validation vehicles (`benchmarks/select_start_state.py`).
- Training builds the same (n, HISTORY_LEN) windows from its rows and calls `kinematics`, so
  train and serve share every number (tested on one track through the predictor).
All fits use the actual sample times, so jitter, dropped frames and repeated stamps are handled
(a fit with fewer than 3 distinct times gives zero acceleration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.frame import MEAN_SPEED_WINDOWS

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


def _column(now) -> np.ndarray | float:
    """`now` as a scalar or an (n, 1) column (training passes one time per row)."""
    now = np.asarray(now, np.float64)
    return now[:, None] if now.ndim == 1 else now


@dataclass
class StartState:
    """Kinematic start state of n agents (float64)."""

    speed: np.ndarray
    accel: np.ndarray
    yaw: np.ndarray
    mean_speed: np.ndarray  # (n, len(MEAN_SPEED_WINDOWS))


def fit_acceleration(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, span: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ax, ay, n_used) of a least-squares quadratic x(t), y(t) over the samples of the last `span` s.

    ht, hx, hy: (n, K) sample times and positions, NaN time = no sample. Rows whose samples
    have fewer than 3 distinct times (a singular fit) get zeros. Vectorised: batched 3x3
    normal equations on times relative to `now`.
    """
    n = ht.shape[0]
    now = _column(now)
    has = np.isfinite(ht)
    valid = has & (now - np.where(has, ht, -np.inf) <= span + _AGE_SLACK)
    tau = np.where(valid, ht - now, 0.0)
    w = valid.astype(np.float64)
    n_used = valid.sum(axis=1)
    t2 = tau * tau
    m = np.stack([w.sum(1), tau.sum(1), t2.sum(1), (t2 * tau).sum(1), (t2 * t2).sum(1)], axis=1)
    a = m[:, [[0, 1, 2], [1, 2, 3], [2, 3, 4]]]
    det = np.linalg.det(a) if n else np.zeros(0)
    scale = np.maximum(m[:, 0] * m[:, 2] * m[:, 4], 1e-300)
    ok = (n_used >= 3) & (np.abs(det) > 1e-9 * scale)
    ax, ay = np.zeros(n), np.zeros(n)
    if ok.any():
        px, py = np.where(valid, hx, 0.0)[ok], np.where(valid, hy, 0.0)[ok]
        tt, t2k = tau[ok], t2[ok]
        b = np.stack([np.stack([px.sum(1), (tt * px).sum(1), (t2k * px).sum(1)], axis=1),
                      np.stack([py.sum(1), (tt * py).sum(1), (t2k * py).sum(1)], axis=1)], axis=2)
        sol = np.linalg.solve(a[ok], b)  # (q, 3, 2): c0 + c1 t + c2 t^2
        ax[ok], ay[ok] = 2.0 * sol[:, 2, 0], 2.0 * sol[:, 2, 1]
    return ax, ay, n_used


def mean_speeds(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, fallback: np.ndarray) -> np.ndarray:
    """(n, W) mean speed over each window of MEAN_SPEED_WINDOWS: displacement from the position `w` s ago.

    The position `w` seconds ago is interpolated between the two samples around it, so a
    jittered or lower frame rate gives what 10 Hz gives; a history shorter than `w` gives
    the mean speed over the span it covers if that is at least MEAN_SPEED_MIN_SPAN, else
    `fallback` (the wire speed).
    """
    n, k = ht.shape
    fallback = np.asarray(fallback, np.float64)
    out = np.repeat(fallback[:, None], len(MEAN_SPEED_WINDOWS), axis=1)
    if n == 0 or k < 2:
        return out
    age = _column(now) - ht  # NaN where no sample
    has = np.isfinite(age)
    rows = np.arange(n)
    oldest = np.argmax(has, axis=1)
    span = np.where(has[rows, oldest], age[rows, oldest], 0.0)
    px, py = hx[:, -1], hy[:, -1]
    for c, w in enumerate(MEAN_SPEED_WINDOWS):
        # newest sample at least w old, and the one after it
        older = has & (age >= w - 1e-6)
        cnt = older.sum(axis=1)
        j = oldest + cnt - 1
        inside = (cnt > 0) & (j < k - 1)
        jj = np.where(inside, j, 0)
        a0, a1 = age[rows, jj], age[rows, jj + 1]
        f = np.clip((a0 - w) / np.maximum(a0 - a1, 1e-9), 0.0, 1.0)
        qx = hx[rows, jj] + f * (hx[rows, jj + 1] - hx[rows, jj])
        qy = hy[rows, jj] + f * (hy[rows, jj + 1] - hy[rows, jj])
        short = (cnt == 0) & (span >= MEAN_SPEED_MIN_SPAN - 1e-6)
        ox, oy = hx[rows, oldest], hy[rows, oldest]
        out[:, c] = np.where(inside, np.hypot(px - qx, py - qy) / w,
                             np.where(short, np.hypot(px - ox, py - oy) / np.where(span > 0, span, 1.0), out[:, c]))
    return out


def kinematics(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, wire_vx: np.ndarray,
               wire_vy: np.ndarray, wire_yaw: np.ndarray, *, accel_span: float | None = None) -> StartState:
    """Start state of each agent: wire speed and velocity heading, causal acceleration and mean speeds.

    `ht, hx, hy` (n, K): the agent's samples, oldest first, the last column the current one
    (NaN time = no sample); `now` a scalar or one time per row. See the module docstring.
    """
    wire_vx, wire_vy = np.asarray(wire_vx, np.float64), np.asarray(wire_vy, np.float64)
    speed = np.hypot(wire_vx, wire_vy)
    yaw = np.where(speed >= MIN_HEADING_SPEED, np.arctan2(wire_vy, wire_vx), np.asarray(wire_yaw, np.float64))
    ax, ay, n_used = fit_acceleration(ht, hx, hy, now, ACCEL_SPAN if accel_span is None else accel_span)
    accel = np.where(n_used >= MIN_FIT_POINTS, ax * np.cos(yaw) + ay * np.sin(yaw), 0.0)
    return StartState(speed, np.clip(accel, -20.0, 20.0), yaw, mean_speeds(ht, hx, hy, now, speed))
