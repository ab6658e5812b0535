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
from flash_ros.jit import maximum, njit

#: Rejection reasons of `admit`, in the order they are tested (a row counts under the first).
REASONS = ('nonfinite', 'off_extent', 'speed', 'size', 'class', 'duplicate', 'over_capacity')
#: Fresh-track reasons of `implausible_motion`.
FRESH_REASONS = ('fresh_jump', 'fresh_accel')
#: Without a map: |x|, |y| (local frame) beyond this are rejected [m] (beyond any UTM coordinate; keeps
#: every later product of positions far from float64 overflow).
NO_MAP_EXTENT = 1.0e7
#: Row code of `_row_reasons` for an admitted row (one past the last index of REASONS).
_ADMITTED = len(REASONS)
#: known[c]: class code c (uint8) is an `ObjectClass` value.
_KNOWN_CLASS_TABLE = np.zeros(256, np.bool_)
_KNOWN_CLASS_TABLE[[int(c) for c in ObjectClass]] = True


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
    if not objs.flags.c_contiguous:  # the kernel's argument type stays the contiguous record array
        objs = np.ascontiguousarray(objs)
    ox, oy = (0.0, 0.0) if origin is None else (float(origin[0]), float(origin[1]))
    if extent is None:  # no map: the region of interest is the local origin
        roi = (0.0, 0.0, 0.0, 0.0)
        box = (-NO_MAP_EXTENT, -NO_MAP_EXTENT, NO_MAP_EXTENT, NO_MAP_EXTENT)
    else:
        lo, hi = np.asarray(extent[0], np.float64), np.asarray(extent[1], np.float64)
        roi = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        m = float(limits.map_margin)
        box = (float(lo[0] - m), float(lo[1] - m), float(hi[0] + m), float(hi[1] + m))
    reason, x, y, ascending, wrap = _row_reasons(objs, ox, oy, *box, float(limits.max_speed),
                                                 np.float32(limits.max_length), np.float32(limits.max_width),
                                                 _KNOWN_CLASS_TABLE)
    if ascending:  # the usual case: the admitted ids come strictly increasing, so no duplicate and no sort
        order = np.flatnonzero(reason == _ADMITTED)
    else:  # duplicates among the rows still in: the first (in the sender's order) is kept
        cand = np.flatnonzero(reason == _ADMITTED)
        order = cand[np.argsort(objs['id'][cand], kind='stable')]
        sid = objs['id'][order]
        dup = np.zeros(sid.size, bool)
        np.equal(sid[1:], sid[:-1], out=dup[1:])
        reason[order[dup]] = 5
        order = order[~dup]  # admitted, sorted by id
    if order.size > limits.max_objects:
        gx = np.maximum(np.maximum(roi[0] - x[order], x[order] - roi[2]), 0.0)
        gy = np.maximum(np.maximum(roi[1] - y[order], y[order] - roi[3]), 0.0)
        dist = np.hypot(gx, gy)  # 0 inside the extent
        nearest = np.sort(np.argsort(dist, kind='stable')[:limits.max_objects])  # stable: ties by lower id
        cut = np.ones(order.size, bool)
        cut[nearest] = False
        reason[order[cut]] = 6
        order = order[nearest]
    for code, c in enumerate(np.bincount(reason, minlength=_ADMITTED + 1)[:_ADMITTED].tolist()):
        counts[REASONS[code]] = c
    # a copy; all rows in, in order (the usual frame): one memcpy, not numpy's record gather (~10x slower)
    out = objs.copy() if order.size == n and ascending else objs[order]
    if wrap:  # only the rows outside [-pi, pi): a yaw in range keeps its exact value
        yaw = out['yaw']
        bad = (yaw < -np.pi) | (yaw >= np.pi)
        out['yaw'][bad] = np.remainder(yaw[bad].astype(np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return out, counts


@njit
def _row_reasons(objs, ox, oy, lo_x, lo_y, hi_x, hi_y, max_speed, max_length, max_width, known):
    """One pass over the rows: (reason code (n,) int8 of the first failing row test, `_ADMITTED` if none; x, y
    in the local frame (n,) float64, 0 - origin where not finite; whether the admitted ids are strictly
    increasing; whether an admitted yaw lies outside [-pi, pi)). The tests are numpy's: float64 positions and
    speeds, float32 sizes against float32 limits."""
    n = objs.size
    reason = np.full(n, _ADMITTED, np.int8)
    x, y = np.empty(n), np.empty(n)
    ascending, wrap = True, False
    prev = -1
    for i in range(n):
        r = objs[i]
        fin = (np.isfinite(r.x) and np.isfinite(r.y) and np.isfinite(r.z) and np.isfinite(r.yaw)
               and np.isfinite(r.vx) and np.isfinite(r.vy) and np.isfinite(r.length) and np.isfinite(r.width))
        xi = (r.x if fin else 0.0) - ox
        yi = (r.y if fin else 0.0) - oy
        x[i], y[i] = xi, yi
        if not fin:
            code = 0
        elif xi < lo_x or xi > hi_x or yi < lo_y or yi > hi_y:
            code = 1
        elif np.hypot(np.float64(r.vx), np.float64(r.vy)) > max_speed:
            code = 2
        elif not (r.length > 0 and r.length <= max_length and r.width > 0 and r.width <= max_width):
            code = 3
        elif not known[r['class']]:
            code = 4
        else:
            continue
        reason[i] = code
    for i in range(n):  # the admitted rows' ids and yaws
        if reason[i] == _ADMITTED:
            r = objs[i]
            if np.int64(r.id) <= prev:
                ascending = False
            prev = np.int64(r.id)
            if r.yaw < -np.pi or r.yaw >= np.pi:
                wrap = True
    return reason, x, y, ascending, wrap


def warm_kernels() -> None:
    """Compile (or load from the cache) the row-test kernel on a two-row frame, writable and read-only (rows
    decoded straight from a message buffer), and the jump test on one history."""
    from flash_ros.frame import empty_objects
    objs = empty_objects(2)
    admit(objs, GateConfig(), None)
    objs.flags.writeable = False
    admit(objs, GateConfig(), None)
    h = np.zeros((1, 3))
    implausible_motion(h, h, h, 0.1, np.zeros(1), np.zeros(1), GateConfig())


def implausible_motion(ht: np.ndarray, hx: np.ndarray, hy: np.ndarray, now: float, x: np.ndarray, y: np.ndarray,
                       limits: GateConfig, fitted_accel: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(jump, accel) bool masks of n agents with an old history (ht, hx, hy: (n, K), NaN time = none) and a new
    sample (x, y) at `now`.

    jump: the distance from the newest old sample is over `max_speed * dt + jump_margin` (dt = now minus that
    sample's time; a repeated stamp allows the margin only). accel: `fitted_accel` (the magnitude of the history
    fit's acceleration with the new sample, if given) is over `max_accel`.
    """
    ht, hx, hy = (np.ascontiguousarray(v, np.float64) for v in (ht, hx, hy))
    jump = np.zeros(ht.shape[0], np.bool_)
    _jump_kernel(ht, hx, hy, float(now), np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64),
                 float(limits.max_speed), float(limits.jump_margin), jump)
    accel = np.zeros(jump.size, bool) if fitted_accel is None else np.asarray(fitted_accel) > limits.max_accel
    return jump, accel & ~jump


@njit
def _jump_kernel(ht, hx, hy, now, x, y, max_speed, jump_margin, jump):
    """jump[i]: the distance from row i's newest old sample (the last finite time) is over
    max_speed * max(now - t, 0) + jump_margin; False without an old sample."""
    n, k = ht.shape
    for i in range(n):
        c = k - 1
        while c >= 0 and not np.isfinite(ht[i, c]):
            c -= 1
        if c < 0:
            continue
        dist = np.hypot(x[i] - hx[i, c], y[i] - hy[i, c])
        jump[i] = dist > max_speed * maximum(now - ht[i, c], 0.0) + jump_margin
