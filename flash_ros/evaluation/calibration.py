"""Calibration of the predicted position covariances: coverage of the truth by the predicted regions.

For the most likely goal, the squared Mahalanobis distance d2 of the true position from
the predicted one under the predicted 2-D covariance is chi-square with 2 degrees of
freedom if the covariance is right, so the truth falls inside the p-ellipse
(d2 <= -2 ln(1 - p)) a share p of the time: `coverage_50` and `coverage_95` per horizon.
For the whole mixture (every goal with its probability), the 95 % highest-density
region is found by sampling the mixture (`MIXTURE_SAMPLES` draws per window and horizon,
fixed seed): the truth is inside if its mixture density is above the 5 % quantile of
the draws' densities.

A per-horizon scale s_h of the covariance (cov * s_h^2) moves d2 to d2 / s_h^2; `fit_scale`
picks the s_h that puts 95 % of the validation truths inside the most likely goal's 95 %
ellipse (`calibrate` CLI, docs/evaluation.md); the predictor applies it (`flash_ros.motion.calibration`).
"""

from __future__ import annotations

import math

import numpy as np

#: chi-square(2) quantiles: the p-ellipse of a 2-D Gaussian is d2 <= -2 ln(1 - p).
Q50 = -2.0 * math.log(0.5)
Q95 = -2.0 * math.log(0.05)
#: Nominal levels of the reliability curve.
LEVELS = np.round(np.arange(0.05, 1.0, 0.05), 2)
MIXTURE_SAMPLES = 400


def _inv2(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and determinant of (..., 2, 2) symmetric matrices (a floor keeps them positive definite)."""
    a, b, d = cov[..., 0, 0] + 1e-9, cov[..., 0, 1], cov[..., 1, 1] + 1e-9
    det = np.maximum(a * d - b * b, 1e-18)
    inv = np.stack([np.stack([d, -b], -1), np.stack([-b, a], -1)], -2) / det[..., None, None]
    return inv, det


def mahalanobis2(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """e^T cov^-1 e for errors (..., 2) and covariances (..., 2, 2)."""
    inv, _ = _inv2(cov)
    return np.einsum('...i,...ij,...j->...', err, inv, err)


def mixture_inside95(mean: np.ndarray, cov: np.ndarray, prob: np.ndarray, ok: np.ndarray, truth: np.ndarray,
                     seed: int = 0) -> np.ndarray:
    """(n, H) 1.0 / 0.0: the truth (n, H, 2) lies in the mixture's 95 % highest-density region, NaN where unknown.

    `mean (n, G, H, 2)`, `cov (n, G, H, 2, 2)`, `prob (n, G)`, `ok (n, G)` which goals exist.
    """
    n, g, h = mean.shape[:3]
    out = np.full((n, h), np.nan)
    if n == 0 or g == 0:
        return out
    w = np.where(ok, prob, 0.0)
    total = w.sum(axis=1, keepdims=True)
    good = (total[:, 0] > 0) & np.isfinite(truth).all(axis=(1, 2)) & np.isfinite(np.where(ok[..., None, None],
                                                                                         mean, 0.0)).all(axis=(1, 2, 3))
    w = w / np.where(total > 0, total, 1.0)
    mean = np.where(ok[:, :, None, None], mean, 0.0)
    cov = np.where(ok[:, :, None, None, None], cov, np.eye(2))
    rng = np.random.default_rng(seed)
    s = MIXTURE_SAMPLES
    # component of every draw (per window, shared by the horizons), then a Gaussian draw of it at each horizon
    cum = np.cumsum(w, axis=1)
    comp = np.minimum((rng.random((n, s))[..., None] > cum[:, None, :]).sum(axis=2), g - 1)  # (n, s)
    rows = np.arange(n)[:, None]
    mu = mean[rows, comp]  # (n, s, h, 2)
    c = cov[rows, comp]  # (n, s, h, 2, 2)
    a, b, d = c[..., 0, 0] + 1e-9, c[..., 0, 1], c[..., 1, 1] + 1e-9
    l11 = np.sqrt(a)
    l21 = b / l11
    l22 = np.sqrt(np.maximum(d - l21 * l21, 1e-18))
    z = rng.standard_normal((n, s, h, 2))
    draws = np.stack([mu[..., 0] + l11 * z[..., 0], mu[..., 1] + l21 * z[..., 0] + l22 * z[..., 1]], -1)
    inv, det = _inv2(cov)  # (n, g, h, ...)

    def density(x):  # x (n, k, h, 2) -> (n, k, h)
        e = x[:, :, None] - mean[:, None]  # (n, k, g, h, 2)
        q = np.einsum('nkghi,nghij,nkghj->nkgh', e, inv, e)
        return np.einsum('ng,nkgh->nkh', w, np.exp(-0.5 * q) / (2 * np.pi * np.sqrt(det))[:, None])

    f_draw = density(draws)
    f_true = density(truth[:, None])[:, 0]
    thr = np.quantile(f_draw, 0.05, axis=1)
    out[good] = (f_true >= thr).astype(np.float64)[good]
    return out


def coverage(d2: np.ndarray, q: float) -> np.ndarray:
    """(5,) share of the reached windows (d2 not NaN) with d2 <= q, per horizon."""
    ok = np.isfinite(d2)
    with np.errstate(invalid='ignore'):
        return np.where(ok.any(axis=0), (ok & (d2 <= q)).sum(axis=0) / np.maximum(ok.sum(axis=0), 1), np.nan)


def reliability(d2: np.ndarray) -> np.ndarray:
    """(len(LEVELS), 5) share of truths inside the most likely goal's p-ellipse for each nominal level p."""
    return np.stack([coverage(d2, -2.0 * math.log(1.0 - p)) for p in LEVELS])


def fit_scale(d2: np.ndarray, target: float = 0.95) -> np.ndarray:
    """(5,) covariance scale s_h (cov * s_h^2): the share `target` of d2 / s_h^2 under its chi-square quantile."""
    q = -2.0 * math.log(1.0 - target)
    out = np.ones(d2.shape[1])
    for h in range(d2.shape[1]):
        col = d2[:, h][np.isfinite(d2[:, h])]
        if col.size:
            out[h] = math.sqrt(float(np.quantile(col, target)) / q)
    return out
