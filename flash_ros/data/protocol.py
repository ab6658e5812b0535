"""The NGSIM highway benchmark protocol (../shared/ngsim/BENCHMARK_PROTOCOL.md), implemented once.

Training, evaluation and tests all import this module so that every figure the
project reports uses the same split, the same samples and the same metrics as
the published tables (CS-LSTM, PiP, SAMMP, Flash).

Rows are `TRACK_DTYPE` structured arrays (see docs/ARCHITECTURE.md) sorted by
(period, vehicle, frame); only the fields `period`, `vehicle`, `frame`, `x`,
`y` and `lane` are used here. A *track* is one (period, vehicle) block.
Positions are in the map frame, a rigid transform of NGSIM Local_X/Local_Y in
metres, so every distance equals the protocol's.

All functions are vectorised: look-ups of "the same track, frame f + k" are one
`searchsorted` on a combined (track, frame) key, which also handles gaps in a
track's frames correctly (a missing frame is simply not found).
"""

from __future__ import annotations

import numpy as np

from flash_ros.data.leaders import is_leader

#: History length in frames (3 s at 10 Hz: states t-30 ... t, 31 states).
HISTORY = 30
#: Future length in frames (5 s at 10 Hz).
FUTURE = 50
#: Frame offsets of the 25 scored points (5 Hz: t+2, t+4, ..., t+50).
SCORE_OFFSETS = np.arange(2, FUTURE + 1, 2)
#: Seconds after the prediction time of the 25 scored points (0.2 ... 5.0).
SCORE_TIMES = SCORE_OFFSETS / 10.0
#: Columns of the 25 scored points that are the reported horizons 1, 2, 3, 4, 5 s.
HORIZON_INDEX = np.array([4, 9, 14, 19, 24])
#: The reported horizons in seconds.
HORIZONS = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
#: Frames either side used by the behaviour label (4 s).
LABEL_SPAN = 40
#: Split names; `split_code` returns indices into this tuple.
SPLITS = ('train', 'val', 'test')
#: Variance [m^2] added to both diagonal entries of every predicted covariance in the NLL,
#: so that a deterministic prediction (zero covariance) still has a finite likelihood.
COV_FLOOR = 0.01

# Frames in one track stay far below this; keys are track * _KEY_STRIDE + frame.
_KEY_STRIDE = np.int64(1 << 32)


class ProtocolError(ValueError):
    """Rows or predictions do not have the shape or order the protocol needs."""


def matlab_round(x) -> np.ndarray:
    """Round half away from zero (MATLAB's `round`), not numpy's round-half-to-even.

    The split boundaries are `round(0.7 M)` and `round(0.8 M)`; with banker's
    rounding a file whose `0.7 M` ends in .5 would move one vehicle across splits.
    """
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def split_code(vehicle_ids, max_id) -> np.ndarray:
    """Split of each vehicle as an int8 index into `SPLITS` (0 train, 1 val, 2 test).

    `max_id` is the largest Vehicle_ID of the vehicle's own file (scalar or one per
    vehicle), so the split never depends on which other files are loaded.
    """
    v = np.asarray(vehicle_ids, dtype=np.int64)
    m = np.asarray(max_id, dtype=np.int64)
    if np.any(m <= 0):
        raise ProtocolError(f'split_code: max_id must be positive, got {m.min()}')
    train_end = matlab_round(0.7 * m)
    val_end = matlab_round(0.8 * m)
    code = np.full(np.broadcast(v, m).shape, 2, dtype=np.int8)
    code[v <= val_end] = 1
    code[v <= train_end] = 0
    return code


def split_of(vehicle_ids, max_id) -> np.ndarray:
    """Split name ('train' | 'val' | 'test') of each vehicle; see `split_code`."""
    return np.asarray(SPLITS)[split_code(vehicle_ids, max_id)]


def split_names_to_code(names) -> np.ndarray:
    """'train' | 'val' | 'test' names to their int8 codes; an unknown name raises."""
    names = np.asarray(names).astype(str)
    code = np.full(names.shape, -1, dtype=np.int8)
    for i, s in enumerate(SPLITS):
        code[names == s] = i
    if np.any(code < 0):
        raise ProtocolError(f'split names must be one of {SPLITS}, got {sorted(set(names[code < 0]))[:5]}')
    return code


def row_split_code(rows: np.ndarray) -> np.ndarray:
    """Split code of every row, with `max_id` the largest vehicle id of the row's period.

    Each period is one recording (one NGSIM file), so this is the protocol's split
    as long as `rows` holds whole files. For a time-cut excerpt (a replica sample, a
    bag) the largest id differs from the full file's: use the split recorded in the
    bag's metadata instead (`windows(..., labels=...)`). Reconstructed leaders (`data.leaders`)
    are in no split (-1) and do not count towards the largest id.
    """
    _check_rows(rows, 'row_split_code')
    if rows.size == 0:
        return np.zeros(0, dtype=np.int8)
    period = rows['period'].astype(np.int64)
    starts = np.flatnonzero(np.r_[True, period[1:] != period[:-1]])
    vehicle = rows['vehicle'].astype(np.int64)
    leader = is_leader(vehicle)
    max_per_block = np.maximum.reduceat(np.where(leader, 0, vehicle), starts)
    counts = np.diff(np.r_[starts, rows.size])
    code = split_code(np.where(leader, 0, vehicle), np.repeat(max_per_block, counts))
    return np.where(leader, np.int8(-1), code).astype(np.int8)


def track_index(rows: np.ndarray) -> np.ndarray:
    """Index of each row's track (consecutive (period, vehicle) blocks numbered 0, 1, ...)."""
    _check_rows(rows, 'track_index')
    if rows.size == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.r_[True, (rows['period'][1:] != rows['period'][:-1]) | (rows['vehicle'][1:] != rows['vehicle'][:-1])]
    return np.cumsum(new) - 1


def _keys(rows: np.ndarray) -> np.ndarray:
    return track_index(rows) * _KEY_STRIDE + rows['frame'].astype(np.int64)


def _check_rows(rows: np.ndarray, where: str) -> None:
    names = rows.dtype.names or ()
    for f in ('period', 'vehicle', 'frame'):
        if f not in names:
            raise ProtocolError(f'{where}: rows need field {f!r} (TRACK_DTYPE), got fields {names}')


def _check_sorted(keys: np.ndarray, where: str) -> None:
    if keys.size > 1 and np.any(np.diff(keys) <= 0):
        bad = int(np.flatnonzero(np.diff(keys) <= 0)[0]) + 1
        raise ProtocolError(f'{where}: rows must be sorted by (period, vehicle, frame) without duplicates; '
                            f'row {bad} breaks the order')


def lookup(rows: np.ndarray, idx, offsets) -> tuple[np.ndarray, np.ndarray]:
    """Row index of frame `frame[idx] + offset` of the same track, for every idx x offset.

    Returns `(index (n, k) int64, found (n, k) bool)`; where not found the index is 0.
    """
    keys = _keys(rows)
    _check_sorted(keys, 'lookup')
    idx = np.asarray(idx, dtype=np.int64)
    off = np.asarray(offsets, dtype=np.int64)
    want = keys[idx][:, None] + off[None, :]
    pos = np.searchsorted(keys, want)
    pos_c = np.minimum(pos, max(keys.size - 1, 0))
    found = (pos < keys.size) & (keys[pos_c] == want) if keys.size else np.zeros(want.shape, bool)
    return np.where(found, pos_c, 0), found


def windows(rows: np.ndarray, split: str | None = None, stride: int = 1, *,
            labels: np.ndarray | None = None) -> np.ndarray:
    """Row indices of the protocol's prediction times t, ascending.

    A row is a sample if its track has frame t-30 (the 31-state history) and frame
    t+1 (at least one future frame, as the reference preprocessing). With `stride`
    > 1 only frames with `frame % stride == 0` are kept: every vehicle present at a
    time is sampled at the same times, which lets a scene be predicted once for all
    its samples. `split` ('train' | 'val' | 'test') keeps one split; the split of each
    row comes from `labels` (per-row split names or codes, e.g. from a bag's
    metadata) or else from `row_split_code` (whole files).
    """
    if stride < 1:
        raise ProtocolError(f'windows: stride must be >= 1, got {stride}')
    keys = _keys(rows)
    _check_sorted(keys, 'windows')
    n = rows.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    _, found = lookup(rows, np.arange(n), [-HISTORY, 1])
    ok = found[:, 0] & found[:, 1]
    if stride > 1:
        ok &= rows['frame'] % stride == 0
    if split is not None:
        if split not in SPLITS:
            raise ProtocolError(f'windows: split must be one of {SPLITS}, got {split!r}')
        if labels is None:
            code = row_split_code(rows)
        else:
            labels = np.asarray(labels)
            if labels.shape != (n,):
                raise ProtocolError(f'windows: labels must have one entry per row ({n}), got shape {labels.shape}')
            code = split_names_to_code(labels) if labels.dtype.kind in 'USO' else labels
        ok &= code == SPLITS.index(split)
    return np.flatnonzero(ok)


def history_index(rows: np.ndarray, idx) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (n, 31) of frames t-30 ... t of each sample and whether each exists."""
    return lookup(rows, idx, np.arange(-HISTORY, 1))


def future_xy(rows: np.ndarray, idx) -> tuple[np.ndarray, np.ndarray]:
    """True positions (n, 25, 2) at t+2, ..., t+50 and valid (n, 25).

    A future cut short by the end of the track is scored only where present:
    missing points are NaN and not valid.
    """
    at, valid = lookup(rows, idx, SCORE_OFFSETS)
    xy = np.stack([rows['x'][at], rows['y'][at]], axis=-1).astype(np.float64)
    xy[~valid] = np.nan
    return xy, valid


def label_lane(lane: np.ndarray, site: str) -> np.ndarray:
    """NGSIM Lane_ID as the behaviour label counts it: on US-101 lanes 6, 7 and 8 (auxiliary, on-ramp,
    off-ramp) are one lane (6); on I-80 every lane is its own. `site` is 'us101' or 'i80'."""
    lane = np.asarray(lane).astype(np.int64)
    site_key = site.lower().replace('-', '').replace('_', '')
    if site_key == 'us101':
        lane = np.where(np.isin(lane, (6, 7, 8)), 6, lane)
    elif site_key != 'i80':
        raise ProtocolError(f"behaviour_labels: site must be 'us101' or 'i80', got {site!r}")
    return lane


def label_lanes(rows: np.ndarray, site: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three lanes (`label_lane` numbers) of every row the behaviour label compares: at t-40, t, t+40.

    The +-40 frames are clipped to the track (its first / last row when the track is
    shorter). Returns `(before, now, after)`, each (n,) int64.
    """
    if 'lane' not in (rows.dtype.names or ()):
        raise ProtocolError('behaviour_labels: rows need field lane (NGSIM Lane_ID)')
    keys = _keys(rows)
    _check_sorted(keys, 'behaviour_labels')
    if rows.size == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z.copy(), z.copy()
    track = keys // _KEY_STRIDE
    # first row with frame >= f-40 in the same track, last row with frame <= f+40 in the same track
    lo = np.searchsorted(keys, keys - LABEL_SPAN, side='left')
    lo = np.where(track[lo] == track, lo, np.arange(rows.size))
    hi = np.searchsorted(keys, keys + LABEL_SPAN, side='right') - 1
    lane = label_lane(rows['lane'], site)
    return lane[lo], lane, lane[hi]


def behaviour_labels(rows: np.ndarray, site: str) -> np.ndarray:
    """Change-lane flag of every row: Lane_ID at t differs from t-40 or t+40 (`label_lanes`).

    The +-40 frames are clipped to the track (its first / last row when the track is
    shorter). On US-101, lanes 6, 7 and 8 (auxiliary, on-ramp, off-ramp) count as one.
    `site` is 'us101' or 'i80'. Every other row is follow-lane.
    """
    before, now, after = label_lanes(rows, site)
    return (before != now) | (after != now)


def horizon_errors(pred, true, valid) -> np.ndarray:
    """Euclidean error (n, 5) of one trajectory per sample at 1..5 s; NaN where the sample ends earlier.

    `pred`, `true`: (n, 25, 2); `valid`: (n, 25). Per-sample errors let strata and
    batches be aggregated later with `aggregate`.
    """
    pred, true, valid = _check_scored(pred, true, valid, 'horizon_errors')
    h = HORIZON_INDEX
    err = np.linalg.norm(pred[:, h] - true[:, h], axis=-1)
    ok = valid[:, h]
    if np.any(ok & ~np.isfinite(err)):
        raise ProtocolError('horizon_errors: non-finite predicted position at a valid scored point')
    return np.where(ok, err, np.nan)


def aggregate(err: np.ndarray, how: str = 'mean') -> tuple[np.ndarray, np.ndarray]:
    """Per-horizon aggregate of per-sample values (n, 5) over the samples that reach it (not NaN).

    `how='rmse'` gives sqrt(mean(e^2)), `how='mean'` the mean. Returns `(value (5,), counts (5,))`;
    value is NaN where no sample reaches the horizon.
    """
    err = np.asarray(err, dtype=np.float64).reshape(-1, 5)
    ok = np.isfinite(err)
    counts = ok.sum(axis=0)
    e = np.where(ok, err, 0.0)
    if how == 'rmse':
        return _safe_div((e ** 2).sum(axis=0), counts, np.sqrt), counts
    if how == 'mean':
        return _safe_div(e.sum(axis=0), counts), counts
    raise ProtocolError(f"aggregate: how must be 'rmse' or 'mean', got {how!r}")


def horizon_metrics(pred, true, valid) -> dict[str, np.ndarray]:
    """RMSE and FDE of one trajectory per sample at 1..5 s, over the samples reaching each horizon.

    `pred`, `true`: (n, 25, 2); `valid`: (n, 25). Returns `rmse (5,)`, `fde (5,)` (NaN
    where no sample reaches the horizon) and `counts (5,)`.
    """
    err = horizon_errors(pred, true, valid)
    rmse, counts = aggregate(err, 'rmse')
    fde, _ = aggregate(err, 'mean')
    return {'rmse': rmse, 'fde': fde, 'counts': counts}


def multimodal_errors(pred, prob, cov, goal_valid, true, valid, cov_floor: float = COV_FLOOR) -> dict[str, np.ndarray]:
    """Per-sample minADE, minFDE and NLL (each (n, 5), NaN where not reached) over all goals.

    Shapes: `pred (n, G, 25, 2)`, `prob (n, G)`, `cov (n, G, 25, 2, 2)`, `goal_valid (n, G)`
    (padding goals are False), `true (n, 25, 2)`, `valid (n, 25)`.
    - minADE(h): min over goals of the mean error over the scored points up to h (0.2 s ... h).
    - minFDE(h): min over goals of the error at h.
    - NLL(h): -log sum_g p_g N(true_h; mu_g, S_g + floor I), the probabilities renormalised over
      the valid goals (uniform if they sum to 0), `cov_floor` [m^2] added to the diagonal so that
      deterministic predictions (zero covariance) stay finite.
    A sample without any valid goal is NaN everywhere. Also returns `ml_goal (n,)`, the column of the
    most likely goal (highest probability, first column among ties; -1 without goals).
    """
    pred = np.asarray(pred, dtype=np.float64)
    prob = np.asarray(prob, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    goal_valid = np.asarray(goal_valid, dtype=bool)
    n = pred.shape[0]
    if pred.ndim != 4 or pred.shape[2:] != (25, 2):
        raise ProtocolError(f'multimodal_errors: pred must be (n, G, 25, 2), got {pred.shape}')
    g = pred.shape[1]
    if prob.shape != (n, g) or goal_valid.shape != (n, g) or cov.shape != (n, g, 25, 2, 2):
        raise ProtocolError(f'multimodal_errors: prob/goal_valid must be ({n}, {g}) and cov ({n}, {g}, 25, 2, 2); '
                            f'got {prob.shape}, {goal_valid.shape}, {cov.shape}')
    _, true, valid = _check_scored(np.zeros((n, 25, 2)), true, valid, 'multimodal_errors')
    h = HORIZON_INDEX
    any_goal = goal_valid.any(axis=1)
    ok = valid[:, h] & any_goal[:, None]
    nan5 = np.full((n, 5), np.nan)
    if g == 0 or n == 0:
        return {'min_ade': nan5, 'min_fde': nan5.copy(), 'nll': nan5.copy(), 'ml_goal': np.full(n, -1)}
    d = pred - true[:, None]  # (n, G, 25, 2)
    err = np.linalg.norm(d, axis=-1)  # (n, G, 25)
    scored = goal_valid[:, :, None] & valid[:, None, :]
    if np.any(scored & ~np.isfinite(err)):
        raise ProtocolError('multimodal_errors: non-finite predicted position at a valid scored point')
    big = np.where(goal_valid[:, :, None], err, np.inf)
    # ADE up to each horizon: a sample reaching h has every earlier point (futures only end early)
    cum = np.cumsum(np.where(scored, err, 0.0), axis=-1)[:, :, h] / (h + 1)
    cum = np.where(goal_valid[:, :, None], cum, np.inf)
    ade = np.where(ok, cum.min(axis=1), np.nan)
    fde = np.where(ok, big[:, :, h].min(axis=1), np.nan)
    w = np.where(goal_valid, np.clip(prob, 0.0, None), 0.0)
    ml_goal = np.where(any_goal, np.argmax(np.where(goal_valid, prob, -np.inf), axis=1), -1)
    tot = w.sum(axis=1, keepdims=True)
    uniform = goal_valid / np.maximum(goal_valid.sum(axis=1, keepdims=True), 1)
    w = np.where(tot > 0, w / np.where(tot > 0, tot, 1.0), uniform)
    s = cov[:, :, h] + cov_floor * np.eye(2)  # (n, G, 5, 2, 2)
    a, b, c = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    det = a * c - b * b
    dx, dy = d[:, :, h, 0], d[:, :, h, 1]
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        maha = (c * dx * dx - 2 * b * dx * dy + a * dy * dy) / det
        logn = -0.5 * maha - np.log(2 * np.pi) - 0.5 * np.log(det)
        logw = np.log(w)[:, :, None]
        terms = np.where(goal_valid[:, :, None] & (w[:, :, None] > 0), logw + logn, -np.inf)
        m = terms.max(axis=1)
        m_safe = np.where(np.isfinite(m), m, 0.0)
        lse = m_safe + np.log(np.exp(terms - m_safe[:, None]).sum(axis=1))
    nll = np.where(ok, -lse, np.nan)
    if np.any(ok & ~np.isfinite(nll)):
        raise ProtocolError('multimodal_errors: non-finite NLL (covariance not positive definite?) at a scored point')
    return {'min_ade': ade, 'min_fde': fde, 'nll': nll, 'ml_goal': ml_goal}


def multimodal_metrics(pred, prob, cov, goal_valid, true, valid, cov_floor: float = COV_FLOOR) -> dict[str, np.ndarray]:
    """minADE, minFDE and NLL at 1..5 s, averaged over the samples reaching each horizon.

    Arguments as `multimodal_errors`. Returns `min_ade`, `min_fde`, `nll` (5,) and `counts (5,)`.
    """
    e = multimodal_errors(pred, prob, cov, goal_valid, true, valid, cov_floor)
    out = {k: aggregate(e[k], 'mean')[0] for k in ('min_ade', 'min_fde', 'nll')}
    out['counts'] = aggregate(e['min_fde'], 'mean')[1]
    return out


def _check_scored(pred, true, valid, where: str):
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    n = true.shape[0] if true.ndim else 0
    if true.shape != (n, 25, 2) or pred.shape != (n, 25, 2) or valid.shape != (n, 25):
        raise ProtocolError(f'{where}: pred and true must be (n, 25, 2) and valid (n, 25); '
                            f'got {pred.shape}, {true.shape}, {valid.shape}')
    return pred, true, valid


def _safe_div(num, den, post=None) -> np.ndarray:
    den = np.asarray(den)
    with np.errstate(invalid='ignore', divide='ignore'):
        out = np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)
    return post(out) if post is not None else out
