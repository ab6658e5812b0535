"""Short per-agent position history and causal kinematics for the predictor.

The wire has positions and velocities but no acceleration, and the motion-profile
experts were trained on speeds and accelerations from a causal quadratic fit of the
last 2 s of positions (`features.causal_kinematics`). The predictor keeps the same
2 s of positions with their time stamps and fits the quadratic at the *actual*
sample times, so irregular frame rates and dropped frames do not bias the fit; at
10 Hz with no gaps the fit equals `causal_kinematics` (tested).
"""

from __future__ import annotations

import numpy as np

#: Samples kept per agent (2 s at 10 Hz plus the current one), as features.KIN_WINDOW.
HISTORY_LEN = 21
#: Oldest sample age used by the fit [s] (20 steps of 0.1 s, with slack for jitter).
HISTORY_SPAN = 2.05
#: Fewer valid samples than this: use the wire velocity and zero acceleration (a 2-3 point
#: fit of noisy positions is worse than the tracker's velocity).
MIN_FIT_POINTS = 5
#: Below this speed [m/s] the velocity direction is noise; the object's yaw is used.
MIN_HEADING_SPEED = 0.5


def fit_kinematics(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares quadratic of x(t), y(t) per row at the valid samples; derivatives at `now`.

    ht, hx, hy: (n, K) sample times and positions, NaN time = no sample. Returns
    (vx, vy, ax, ay, n_valid). Rows with fewer than 3 samples get a linear fit (zero
    acceleration), fewer than 2 get zeros. Vectorised: batched 3x3 normal equations.
    """
    valid = np.isfinite(ht) & (now - np.where(np.isfinite(ht), ht, -np.inf) <= HISTORY_SPAN)
    tau = np.where(valid, ht - now, 0.0)
    w = valid.astype(np.float64)
    n_valid = valid.sum(axis=1)
    # moments sum w t^k, k = 0..4, and sum w t^k x, k = 0..2
    t1 = tau
    t2 = tau * tau
    mom = np.stack([w.sum(1), (w * t1).sum(1), (w * t2).sum(1), (w * t2 * t1).sum(1), (w * t2 * t2).sum(1)], axis=1)
    px = np.where(valid, hx, 0.0)
    py = np.where(valid, hy, 0.0)
    bx = np.stack([(w * px).sum(1), (w * t1 * px).sum(1), (w * t2 * px).sum(1)], axis=1)
    by = np.stack([(w * py).sum(1), (w * t1 * py).sum(1), (w * t2 * py).sum(1)], axis=1)
    n = ht.shape[0]
    vx, vy, ax, ay = (np.zeros(n) for _ in range(4))
    quad = n_valid >= 3
    if quad.any():
        a = mom[quad][:, [[0, 1, 2], [1, 2, 3], [2, 3, 4]]]
        sol = np.linalg.solve(a, np.stack([bx[quad], by[quad]], axis=2))  # (q, 3, 2): c0 + c1 t + c2 t^2
        vx[quad], vy[quad] = sol[:, 1, 0], sol[:, 1, 1]
        ax[quad], ay[quad] = 2.0 * sol[:, 2, 0], 2.0 * sol[:, 2, 1]
    lin = n_valid == 2
    if lin.any():
        a = mom[lin][:, [[0, 1], [1, 2]]]
        sol = np.linalg.solve(a, np.stack([bx[lin][:, :2], by[lin][:, :2]], axis=2))
        vx[lin], vy[lin] = sol[:, 1, 0], sol[:, 1, 1]
    return vx, vy, ax, ay, n_valid


def kinematics(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, wire_vx: np.ndarray,
               wire_vy: np.ndarray, wire_yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speed, longitudinal acceleration, velocity heading) of each agent, causal.

    The quadratic fit is used once MIN_FIT_POINTS samples exist; before that the
    wire velocity with zero acceleration. Below MIN_HEADING_SPEED the heading is the
    object's yaw.
    """
    vx, vy, ax, ay, n_valid = fit_kinematics(ht, hx, hy, now)
    use_fit = n_valid >= MIN_FIT_POINTS
    vx = np.where(use_fit, vx, wire_vx)
    vy = np.where(use_fit, vy, wire_vy)
    speed = np.hypot(vx, vy)
    yaw = np.where(speed >= MIN_HEADING_SPEED, np.arctan2(vy, vx), wire_yaw)
    accel = np.where(use_fit, ax * np.cos(yaw) + ay * np.sin(yaw), 0.0)
    return speed, accel, yaw
