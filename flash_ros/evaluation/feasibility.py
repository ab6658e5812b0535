"""Physical feasibility of trajectories (paper, qualitative analysis): acceleration and jerk limit violations.

Predicted and true trajectories are judged the same way, on the scored 5 Hz points
(0.2 s) with the position at the prediction time in front: velocity, acceleration
and jerk by finite differences, split along and across the direction of travel
(the mean velocity direction of the two steps around each acceleration sample).
A step violates a limit where |acceleration| > `accel_limit` or |jerk| > `jerk_limit`;
each part (longitudinal, lateral) is counted separately. Real NGSIM positions are
noisy, so the ground truth has its own, high, rates: they are reported beside the
methods' so the counts can be read against them.
"""

from __future__ import annotations

import numpy as np

#: Default limits: |a| above 8 m/s^2 is beyond a passenger car's braking on dry asphalt (about 0.8 g);
#: |jerk| above 10 m/s^3 is several times the comfort bound (about 2 m/s^3) of normal driving.
ACCEL_LIMIT = 8.0
JERK_LIMIT = 10.0
#: Kinds of violation, the columns of `violations`.
KINDS = ('lon_accel', 'lat_accel', 'lon_jerk', 'lat_jerk')


def violations(start: np.ndarray, points: np.ndarray, valid: np.ndarray, heading: np.ndarray, dt: float, *,
               accel_limit: float = ACCEL_LIMIT, jerk_limit: float = JERK_LIMIT) -> tuple[np.ndarray, np.ndarray]:
    """Violating steps of n trajectories: `(counts (n, 4) in KINDS order, steps (n, 2))`.

    `start (n, 2)` is the position at t = 0, `points (n, K, 2)` the positions at dt, 2 dt, ...,
    `valid (n, K)` which of them exist; `heading (n,)` [rad] is the direction used where the
    vehicle stands still. `steps[:, 0]` counts the acceleration samples that could be formed
    (three valid consecutive points), `steps[:, 1]` the jerk samples (four).
    """
    n = start.shape[0]
    p = np.concatenate([np.asarray(start, np.float64)[:, None, :], np.asarray(points, np.float64)], axis=1)
    ok = np.concatenate([np.ones((n, 1), bool), np.asarray(valid, bool)], axis=1) & np.isfinite(p).all(axis=2)
    p = np.where(ok[..., None], p, 0.0)
    v = np.diff(p, axis=1) / dt  # (n, K, 2), at the mid-steps
    ok_v = ok[:, 1:] & ok[:, :-1]
    a = np.diff(v, axis=1) / dt  # (n, K-1, 2), at the points 1..K-1
    ok_a = ok_v[:, 1:] & ok_v[:, :-1]
    u = v[:, 1:] + v[:, :-1]
    norm = np.hypot(u[..., 0], u[..., 1])
    still = norm < 2.0 * 0.5  # mean speed under 0.5 m/s: the direction of travel is the heading
    c = np.where(still, np.cos(heading)[:, None], u[..., 0] / np.where(still, 1.0, norm))
    s = np.where(still, np.sin(heading)[:, None], u[..., 1] / np.where(still, 1.0, norm))
    a_lon = a[..., 0] * c + a[..., 1] * s
    a_lat = -a[..., 0] * s + a[..., 1] * c
    j_lon = np.diff(a_lon, axis=1) / dt
    j_lat = np.diff(a_lat, axis=1) / dt
    ok_j = ok_a[:, 1:] & ok_a[:, :-1]
    counts = np.stack([(ok_a & (np.abs(a_lon) > accel_limit)).sum(axis=1),
                       (ok_a & (np.abs(a_lat) > accel_limit)).sum(axis=1),
                       (ok_j & (np.abs(j_lon) > jerk_limit)).sum(axis=1),
                       (ok_j & (np.abs(j_lat) > jerk_limit)).sum(axis=1)], axis=1)
    return counts.astype(np.int64), np.stack([ok_a.sum(axis=1), ok_j.sum(axis=1)], axis=1).astype(np.int64)


def summary(counts: np.ndarray, steps: np.ndarray, *, accel_limit: float = ACCEL_LIMIT,
            jerk_limit: float = JERK_LIMIT) -> dict:
    """JSON block: per kind, violating steps, steps judged, their share and the share of trajectories with any."""
    out = {'accel_limit': accel_limit, 'jerk_limit': jerk_limit, 'trajectories': int(counts.shape[0])}
    for k, kind in enumerate(KINDS):
        judged = steps[:, 0 if 'accel' in kind else 1]
        bad = counts[:, k]
        n_steps, n_bad = int(judged.sum()), int(bad.sum())
        has = judged > 0
        out[kind] = {'steps': n_bad, 'steps_judged': n_steps, 'share_steps': n_bad / n_steps if n_steps else None,
                     'trajectories': int((bad > 0).sum()),
                     'share_trajectories': float((bad > 0)[has].mean()) if has.any() else None}
    acc = counts[:, :2].sum(axis=1) > 0
    jerk = counts[:, 2:].sum(axis=1) > 0
    has = steps[:, 0] > 0
    out['share_trajectories_any'] = float((acc | jerk)[has].mean()) if has.any() else None
    return out
