"""Plausibility gates at the predictor's door: a tracker glitch costs one row, counted, and nothing else.

Every input path (PointCloud2 table, flash_msgs, Autoware, bags, the NGSIM reader, the evaluator)
reaches the core through `Predictor.step`, which calls `admit` first: so the gates have one
definition and one place. A row is rejected, with one reason (the first that applies, in
REASONS order), when it is not a physical vehicle of the map:

- `nonfinite`: NaN / inf in any float field;
- `off_extent`: position outside the map's extent plus `gates.map_margin` (no map: beyond
  NO_MAP_EXTENT of the local origin);
- `speed`: |(vx, vy)| over `gates.max_speed`;
- `size`: length outside (0, max_length] or width outside (0, max_width];
- `class`: an object class the predictor does not know (not an `ObjectClass` value);
- `duplicate`: an id already admitted in the frame (the first row is kept);
- `over_capacity`: beyond `gates.max_objects`; the rows kept are the nearest to the map's extent
  (distance 0 inside it; ties: lower id), so memory and time per frame are bounded.
A yaw outside [-pi, pi) is wrapped into it (not rejected). Rows are returned sorted by id.

`implausible_motion` is the second gate, against the agent's own history: an admitted row whose
jump from the agent's last sample needs more than `max_speed` (plus `jump_margin`), or whose
history fit needs more than `max_accel`, is not the same vehicle: the predictor starts a fresh
track for the id instead of fitting it into the old one.
"""

from __future__ import annotations

import numpy as np

from flash_ros.config import GateConfig
from flash_ros.frame import ObjectClass

#: Rejection reasons of `admit`, in the order they are tested (a row counts under the first).
REASONS = ('nonfinite', 'off_extent', 'speed', 'size', 'class', 'duplicate', 'over_capacity')
#: Fresh-track reasons of `implausible_motion`.
FRESH_REASONS = ('fresh_jump', 'fresh_accel')
#: Without a map: |x|, |y| (local frame) beyond this are rejected [m] (beyond any UTM coordinate; keeps
#: every later product of positions far from float64 overflow).
NO_MAP_EXTENT = 1.0e7
_FLOATS = ('x', 'y', 'z', 'yaw', 'vx', 'vy', 'length', 'width')
_KNOWN_CLASSES = np.array(sorted(int(c) for c in ObjectClass), dtype=np.int64)


def empty_counts() -> dict[str, int]:
    return dict.fromkeys(REASONS + FRESH_REASONS, 0)


def admit(objects: np.ndarray, limits: GateConfig, extent: tuple[np.ndarray, np.ndarray] | None,
          origin: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, int]]:
    """(admitted rows sorted by id, yaw wrapped; {reason: rows rejected}) of one frame's OBJECT_DTYPE rows.

    `extent`: (lo, hi) corners of the map in its local frame (`RoadMap.bounds`), None = no map;
    `origin`: the map-frame position of the local frame's origin (subtracted from x, y first).
    """
    counts = empty_counts()
    objs = np.asarray(objects).reshape(-1)
    n = objs.size
    if n == 0:
        return objs.copy(), counts
    ox, oy = (0.0, 0.0) if origin is None else (float(origin[0]), float(origin[1]))
    reason = np.full(n, len(REASONS), np.int8)  # index into REASONS; len(REASONS) = admitted

    def reject(mask: np.ndarray, code: int) -> None:
        reason[mask & (reason == len(REASONS))] = code

    finite = np.ones(n, bool)
    for name in _FLOATS:
        finite &= np.isfinite(objs[name])
    reject(~finite, 0)
    # the tests below only look at finite rows (NaN comparisons are False, so no warnings either)
    x = np.where(finite, objs['x'], 0.0) - ox
    y = np.where(finite, objs['y'], 0.0) - oy
    if extent is None:  # no map: the region of interest is the local origin
        roi_lo = roi_hi = np.zeros(2)
        lo, hi = np.full(2, -NO_MAP_EXTENT), np.full(2, NO_MAP_EXTENT)
    else:
        roi_lo, roi_hi = np.asarray(extent[0], np.float64), np.asarray(extent[1], np.float64)
        lo, hi = roi_lo - limits.map_margin, roi_hi + limits.map_margin
    reject((x < lo[0]) | (x > hi[0]) | (y < lo[1]) | (y > hi[1]), 1)
    vx = np.where(finite, objs['vx'], 0.0).astype(np.float64)
    vy = np.where(finite, objs['vy'], 0.0).astype(np.float64)
    reject(np.hypot(vx, vy) > limits.max_speed, 2)
    length, width = objs['length'], objs['width']
    reject(~((length > 0) & (length <= limits.max_length) & (width > 0) & (width <= limits.max_width)), 3)
    reject(~np.isin(objs['class'].astype(np.int64), _KNOWN_CLASSES), 4)
    ok = reason == len(REASONS)
    ids = objs['id']
    # duplicates among the rows still in: the first (in the sender's order) is kept
    cand = np.flatnonzero(ok)
    order = cand[np.argsort(ids[cand], kind='stable')]
    sid = ids[order]
    dup = np.r_[False, sid[1:] == sid[:-1]] if sid.size else np.zeros(0, bool)
    reason[order[dup]] = 5
    order = order[~dup]  # admitted, sorted by id
    if order.size > limits.max_objects:
        gx = np.maximum(np.maximum(roi_lo[0] - x[order], x[order] - roi_hi[0]), 0.0)
        gy = np.maximum(np.maximum(roi_lo[1] - y[order], y[order] - roi_hi[1]), 0.0)
        dist = np.hypot(gx, gy)  # 0 inside the extent
        nearest = np.sort(np.argsort(dist, kind='stable')[:limits.max_objects])  # stable: ties by lower id
        cut = np.ones(order.size, bool)
        cut[nearest] = False
        reason[order[cut]] = 6
        order = order[nearest]
    for code, name in enumerate(REASONS):
        counts[name] = int(np.count_nonzero(reason == code))
    out = objs[order]  # a copy
    if out.size and out.flags.owndata is False:
        out = out.copy()
    yaw = out['yaw']
    wrap = (yaw < -np.pi) | (yaw >= np.pi)
    if wrap.any():  # only the rows outside: a yaw in range keeps its exact value
        out['yaw'][wrap] = np.remainder(yaw[wrap].astype(np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return out, counts


def implausible_motion(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, x: np.ndarray, y: np.ndarray,
                       limits: GateConfig, fitted_accel: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(jump, accel) bool masks of n agents with an old history (ht, hx, hy: (n, K), NaN time = none) and a new
    sample (x, y) at `now`.

    jump: the distance from the newest old sample is over `max_speed * dt + jump_margin` (dt = now minus that
    sample's time; a repeated stamp allows the margin only). accel: `fitted_accel` (the magnitude of the history
    fit's acceleration with the new sample, if given) is over `max_accel`.
    """
    n = ht.shape[0]
    jump = np.zeros(n, bool)
    if n:
        has = np.isfinite(ht)
        last = ht.shape[1] - 1 - np.argmax(has[:, ::-1], axis=1)
        rows = np.arange(n)
        any_old = has[rows, last]
        lt = np.where(any_old, ht[rows, last], now)
        dist = np.hypot(x - np.where(any_old, hx[rows, last], x), y - np.where(any_old, hy[rows, last], y))
        allowed = limits.max_speed * np.maximum(now - lt, 0.0) + limits.jump_margin
        jump = any_old & (dist > allowed)
    accel = np.zeros(n, bool) if fitted_accel is None else np.asarray(fitted_accel) > limits.max_accel
    return jump, accel & ~jump
