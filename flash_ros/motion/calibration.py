"""Per-horizon scale of the predicted position covariances, fitted on validation data (docs/evaluation.md).

`<model dir>/calibration.json` holds `cov_scale`, five factors s_h at 1..5 s; the
predictor multiplies every Flash covariance at time t by s(t)^2 (s held before 1 s and
after 5 s, linear between) when `trajectory.calibrated` is true. The file is written
by the `calibrate` CLI (flash_ros.cli.calibrate) from the most likely goal's coverage
on the real US-101 validation vehicles; without the file nothing is scaled.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: File of the fitted scale, next to the expert weights.
CALIBRATION_FILE = 'calibration.json'


class CalibrationError(ValueError):
    """calibration.json is unreadable or its scale is not 5 positive numbers."""


def load_scale(model_dir: str | Path | None) -> np.ndarray | None:
    """(5,) per-horizon scale at 1..5 s from `<model_dir>/calibration.json` (bundled weights if None), or None."""
    from flash_ros.frame import MODELS_DIR as BUNDLED_DIR
    path = Path(model_dir or BUNDLED_DIR) / CALIBRATION_FILE
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
    except ValueError as exc:
        raise CalibrationError(f'{path}: not valid JSON: {exc}') from None
    scale = np.asarray(doc.get('cov_scale'), dtype=np.float64)
    if scale.shape != (5,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise CalibrationError(f'{path}: cov_scale must be 5 positive numbers (1..5 s), got {doc.get("cov_scale")!r}')
    return scale


def scale_on_grid(scale: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Covariance factor s(t)^2 on a time grid: s_h at 1..5 s, held before 1 s and after 5 s, linear between."""
    return np.interp(t, np.arange(1.0, 6.0), np.asarray(scale, np.float64)) ** 2
