"""The mixture of motion-profile experts (numpy inference) and the CV / DA profile baselines.

Each expert is a small MDN (paper, "Motion Profile Prediction"): two fully connected
layers of 64 and 32 units with ReLU and a head with one Gaussian component (M = 1)
of diagonal covariance over the distances travelled along the path at 1..5 s.

The network predicts the *residual* over constant velocity, normalised per horizon:
`d_k = v k + y_mean_k + y_std_k * mu_k`, `sd_k = y_std_k * exp(s_k)`. This keeps the
target near zero mean for every speed, so a 64-32 network trained for a few epochs
does not spend its capacity learning `v k`.

Inference is numpy, not torch: at 10-500 rows a forward pass is a few tiny matrix
products, where torch's per-call dispatch dominates (see benchmarks/bench_profiles_
inference.py), and the node then never imports torch. The input normalisation and
the column selection of each expert are folded into its first layer at load time.

Files of a model folder (all flat, so setup.py's `models/*` ships them):
`expert_XX.npz` (weights + normalisation), `expert_XX.json` (card),
`baselines.json` (CV/DA variances and the DA decay time).
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flash_ros.frame import MODELS_DIR
from flash_ros.profiles.layout import (
    FEATURE_LAYOUT,
    HORIZONS,
    N_EXPERTS,
    N_FEATURES,
    ProfileInputs,
    card_columns,
)

#: The shipped weights.
BUNDLED_DIR = MODELS_DIR
BASELINES_FILE = 'baselines.json'
#: log-sd of the MDN head is clipped to this range (sd factor e^-7 ... e^7 of y_std).
LOG_SD_RANGE = (-7.0, 7.0)
#: Physical envelope of a predicted profile: no faster than holding +MAX_ACCEL from now, no slower
#: than braking at MAX_DECEL to a stop [m/s^2]. A safety net for inputs far outside the training data.
MAX_ACCEL = 4.0
MAX_DECEL = 9.0
_ARRAYS = ('w1', 'b1', 'w2', 'b2', 'w3', 'b3', 'x_mean', 'x_std', 'y_mean', 'y_std')


class ModelError(RuntimeError):
    """A model file is missing, unreadable or inconsistent; the message names the file."""


def weight_file(index: int) -> str:
    return f'expert_{index:02d}.npz'


def card_file(index: int) -> str:
    return f'expert_{index:02d}.json'


@dataclass
class Expert:
    """One trained expert: MLP weights (float32 as stored) and its normalisation."""

    index: int
    w1: np.ndarray  # (F_e, 64)
    b1: np.ndarray
    w2: np.ndarray  # (64, 32)
    b2: np.ndarray
    w3: np.ndarray  # (32, 10): 5 means then 5 log-sds
    b3: np.ndarray
    x_mean: np.ndarray  # (F_e,)
    x_std: np.ndarray
    y_mean: np.ndarray  # (5,) residual over CV [m]
    y_std: np.ndarray
    card: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        cols = card_columns(self.index, self.card)
        f = len(cols)
        shapes = {'w1': (f, None), 'b1': (None,), 'w2': (None, None), 'b2': (None,), 'w3': (None, 10),
                  'b3': (10,), 'x_mean': (f,), 'x_std': (f,), 'y_mean': (5,), 'y_std': (5,)}
        for name, want in shapes.items():
            got = getattr(self, name).shape
            if len(got) != len(want) or any(w is not None and w != g for w, g in zip(want, got, strict=True)):
                raise ValueError(f'expert {self.index}: {name} has shape {got}, expected {want} (None = any)')
        if self.w1.shape[1] != self.w2.shape[0] or self.w2.shape[1] != self.w3.shape[0]:
            raise ValueError(f'expert {self.index}: layer sizes do not chain: {self.w1.shape} {self.w2.shape} '
                             f'{self.w3.shape}')
        if np.any(self.x_std <= 0) or np.any(self.y_std <= 0):
            raise ValueError(f'expert {self.index}: normalisation sd must be positive')
        for name in _ARRAYS:
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f'expert {self.index}: {name} has non-finite values')
        # fold column selection + input normalisation into a full-width first layer (float64)
        w1 = self.w1.astype(np.float64) / self.x_std.astype(np.float64)[:, None]
        self._w1 = np.zeros((N_FEATURES, w1.shape[1]))
        self._w1[cols] = w1
        self._b1 = self.b1.astype(np.float64) - (self.x_mean.astype(np.float64) / self.x_std) @ self.w1
        self._w2, self._b2 = self.w2.astype(np.float64), self.b2.astype(np.float64)
        self._w3, self._b3 = self.w3.astype(np.float64), self.b3.astype(np.float64)
        self._ym, self._ys = self.y_mean.astype(np.float64), self.y_std.astype(np.float64)
        #: 1: the network predicts the residual over CV (the default), 0: the distances themselves (an ablation)
        self._cv = 1.0 if self.card.get('residual_over_cv', True) else 0.0

    def raw_head(self, x: np.ndarray) -> np.ndarray:
        """Network output (n, 10) in normalised residual units for raw feature rows (n, N_FEATURES)."""
        h = x @ self._w1
        h += self._b1
        np.maximum(h, 0.0, out=h)
        h = h @ self._w2
        h += self._b2
        np.maximum(h, 0.0, out=h)
        out = h @ self._w3
        out += self._b3
        return out

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (n, 5) of the distance along the path at 1..5 s [m, m^2]."""
        n = len(x)
        return _decode(x, self.raw_head(x), np.broadcast_to(self._ym, (n, 5)), np.broadcast_to(self._ys, (n, 5)),
                       self._cv)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k), dtype=np.float32) for k in _ARRAYS}


@dataclass
class Baselines:
    """Fitted uncertainty of the CV and DA profiles: per-horizon variance of their errors [m^2]."""

    cv_var: np.ndarray  # (5,)
    da_var: np.ndarray  # (5,)
    da_tau: float  # decay time of the acceleration [s]
    card: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {'cv_var': [float(v) for v in self.cv_var], 'da_var': [float(v) for v in self.da_var],
                'da_tau': float(self.da_tau), **self.card}

    @staticmethod
    def from_json(doc: dict, where: str) -> Baselines:
        try:
            cv = np.asarray(doc['cv_var'], dtype=np.float64)
            da = np.asarray(doc['da_var'], dtype=np.float64)
            tau = float(doc['da_tau'])
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f'{where}: needs cv_var[5], da_var[5], da_tau ({exc!r})') from None
        if cv.shape != (5,) or da.shape != (5,) or np.any(~(cv > 0)) or np.any(~(da > 0)) or not tau > 0:
            raise ModelError(f'{where}: cv_var and da_var must be 5 positive numbers and da_tau > 0')
        card = {k: v for k, v in doc.items() if k not in ('cv_var', 'da_var', 'da_tau')}
        return Baselines(cv, da, tau, card)


def cv_mean(speed) -> np.ndarray:
    """Constant velocity: d_k = v t_k (v clipped at 0)."""
    v = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    return v[:, None] * HORIZONS


def da_mean(speed, accel, tau: float) -> np.ndarray:
    """Decaying acceleration a(t) = a0 exp(-t / tau), speed clipped at 0 (no reversing).

    v(t) = v0 + a0 tau (1 - e^(-t/tau)); d(t) = v0 t + a0 tau (t - tau (1 - e^(-t/tau))).
    If the speed reaches 0 at t* (braking hard enough), the vehicle stays at d(t*).
    """
    v0 = np.maximum(np.asarray(speed, dtype=np.float64), 0.0)[:, None]
    a0 = np.asarray(accel, dtype=np.float64)[:, None]
    t = HORIZONS[None, :]

    def dist(tt):
        return v0 * tt + a0 * tau * (tt - tau * (1.0 - np.exp(-tt / tau)))

    # stop time where v(t*) = 0: 1 - exp(-t*/tau) = -v0 / (a0 tau), solvable when that is < 1
    with np.errstate(divide='ignore', invalid='ignore'):
        q = np.where(a0 < 0, -v0 / (a0 * tau), np.inf)
        t_stop = np.where(q < 1.0, -tau * np.log1p(-np.minimum(q, 1.0 - 1e-12)), np.inf)
    d = np.where(t < t_stop, dist(t), dist(np.where(np.isfinite(t_stop), t_stop, 0.0)))
    return np.maximum.accumulate(np.maximum(d, 0.0), axis=1)


_BASELINE_CACHE: dict[Path, Baselines] = {}


def _read_json(path: Path, what: str, missing_hint: str = ''):
    """A JSON file of the model folder; a missing or unreadable one raises ModelError naming it."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelError(f'{path}: {what} not found{missing_hint}') from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelError(f'{path}: cannot read {what}: {exc}') from None


def load_baselines(dir: str | Path | None = None) -> Baselines:
    d = Path(dir) if dir else BUNDLED_DIR
    path = d / BASELINES_FILE
    if path in _BASELINE_CACHE:
        return _BASELINE_CACHE[path]
    doc = _read_json(path, 'baseline file', ' (run `train` or set model_dir)')
    out = Baselines.from_json(doc, str(path))
    _BASELINE_CACHE[path] = out
    return out


def cv_profile(speed, baselines: Baselines | None = None) -> tuple[np.ndarray, np.ndarray]:
    """CV profile: mean (m, 5) and the fitted per-horizon variance of CV errors (m, 5)."""
    b = baselines or load_baselines()
    mean = cv_mean(speed)
    return mean, np.broadcast_to(b.cv_var, mean.shape).copy()


def da_profile(speed, accel, baselines: Baselines | None = None) -> tuple[np.ndarray, np.ndarray]:
    """DA profile: mean (m, 5) with the fitted decay time, and its fitted per-horizon variance (m, 5)."""
    b = baselines or load_baselines()
    mean = da_mean(speed, accel, b.da_tau)
    return mean, np.broadcast_to(b.da_var, mean.shape).copy()


def gaussian_nll(y, mean, var) -> np.ndarray:
    """Per-horizon negative log-likelihood (n, 5) of distances y under N(mean, var) [nats]."""
    y, mean, var = (np.asarray(a, dtype=np.float64) for a in (y, mean, var))
    return 0.5 * (np.log(2 * math.pi * var) + (y - mean) ** 2 / var)


def _decode(x: np.ndarray, out: np.ndarray, ym: np.ndarray, ys: np.ndarray, cv=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Network outputs (normalised residuals over CV; `cv` 0 where they are the distances) to mean and variance."""
    speed = np.maximum(x[:, 0].astype(np.float64), 0.0)[:, None]
    mean = cv * speed * HORIZONS + ym + ys * out[:, :5]
    sd = ys * np.exp(np.clip(out[:, 5:], *LOG_SD_RANGE))
    hi = speed * HORIZONS + 0.5 * MAX_ACCEL * HORIZONS ** 2
    t_stop = np.minimum(HORIZONS, speed / MAX_DECEL)
    lo = speed * t_stop - 0.5 * MAX_DECEL * t_stop ** 2
    # a vehicle does not reverse on a highway: distances are >= 0 and non-decreasing
    mean = np.maximum.accumulate(np.clip(mean, lo, hi), axis=1)
    return mean, sd * sd


class ProfileModel:
    """The 20 experts plus the fitted baselines; `predict` routes each row to its expert."""

    def __init__(self, experts: list[Expert], baselines: Baselines, source: str = '<memory>') -> None:
        if len(experts) != N_EXPERTS or [e.index for e in experts] != list(range(N_EXPERTS)):
            raise ModelError(f'{source}: need experts 0..{N_EXPERTS - 1} in order, got {[e.index for e in experts]}')
        self.experts = experts
        self.baselines = baselines
        self.source = source
        self._ym = np.stack([e._ym for e in experts])
        self._ys = np.stack([e._ys for e in experts])
        self._cv = np.array([e._cv for e in experts])

    @classmethod
    def load(cls, dir: str | Path | None = None) -> ProfileModel:
        """Load a model folder (None or '' = the bundled weights); any missing or bad file raises ModelError."""
        d = Path(dir) if dir else BUNDLED_DIR
        if not d.is_dir():
            raise ModelError(f'{d}: model folder not found')
        experts = [_load_expert(d, i) for i in range(N_EXPERTS)]
        return cls(experts, load_baselines(d), str(d))

    def save(self, dir: str | Path) -> None:
        d = Path(dir)
        d.mkdir(parents=True, exist_ok=True)
        for e in self.experts:
            np.savez(d / weight_file(e.index), **e.arrays())
            (d / card_file(e.index)).write_text(json.dumps(e.card, indent=1) + '\n')
        (d / BASELINES_FILE).write_text(json.dumps(self.baselines.to_json(), indent=1) + '\n')
        _BASELINE_CACHE.pop(d / BASELINES_FILE, None)

    def predict(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (m, 5) of the distance along the path at 1..5 s, one batched call per expert."""
        m = len(inputs)
        x = np.asarray(inputs.x)
        if x.shape != (m, N_FEATURES):
            raise ValueError(f'ProfileModel.predict: x must be ({m}, {N_FEATURES}), got {x.shape}')
        if m == 0:
            return np.empty((0, 5)), np.empty((0, 5))
        expert = np.asarray(inputs.expert)
        if expert.min() < 0 or expert.max() >= N_EXPERTS:
            raise ValueError(f'ProfileModel.predict: expert indices must be in 0..{N_EXPERTS - 1}')
        x = x.astype(np.float64, copy=False)
        out = np.empty((m, 10))
        order = np.argsort(expert, kind='stable')
        bounds = np.searchsorted(expert[order], np.arange(N_EXPERTS + 1))
        for e in np.flatnonzero(np.diff(bounds)):
            rows = order[bounds[e]:bounds[e + 1]]
            out[rows] = self.experts[e].raw_head(x[rows])
        return _decode(x, out, self._ym[expert], self._ys[expert], self._cv[expert][:, None])

    def cv(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray]:
        return cv_profile(inputs.speed, self.baselines)

    def da(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray]:
        return da_profile(inputs.speed, inputs.accel, self.baselines)


def _load_expert(d: Path, index: int) -> Expert:
    path = d / weight_file(index)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in _ARRAYS}
    except FileNotFoundError:
        raise ModelError(f'{path}: expert weight file not found (run `train` or set model_dir)') from None
    except KeyError as exc:
        raise ModelError(f'{path}: expert weight file lacks array {exc}') from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ModelError(f'{path}: cannot read expert weight file: {exc}') from None
    card_path = d / card_file(index)
    card = _read_json(card_path, 'expert card')
    layout = card.get('feature_layout', 1) if isinstance(card, dict) else None
    if layout != FEATURE_LAYOUT:
        raise ModelError(f'{card_path}: trained for feature layout {layout}, this code reads layout {FEATURE_LAYOUT} '
                         f'(profiles.layout.FEATURE_LAYOUT): retrain with `train`')
    try:
        return Expert(index, **arrays, card=card)
    except ValueError as exc:
        raise ModelError(f'{path}: {exc}') from None
