"""The mixture of motion-profile experts (numpy inference) and the CV / DA profile baselines.

Each expert is a small MDN (paper, "Motion Profile Prediction"): two fully connected
layers of 64 and 32 units with ReLU and a head with one Gaussian component (M = 1)
of diagonal covariance over the distances travelled along the path at 1..5 s.

The network predicts the *residual* over constant velocity, normalised per horizon:
`d_k = v k + y_mean_k + y_std_k * mu_k`, `sd_k = y_std_k * exp(s_k)`. This keeps the
target near zero mean for every speed, so a 64-32 network trained for a few epochs
does not spend its capacity learning `v k`.

Inference is numpy and one compiled kernel, not torch: at 10-500 rows a forward pass is a
few tiny matrix products, where torch's (and numpy's) per-call dispatch dominates (see
benchmarks/bench_profiles_inference.py), and the node then never imports torch. The input
normalisation is folded into each expert's first layer at load time; the first layer reads
only the expert's own columns. `_experts_kernel` runs every row through its expert and
decodes it in one call (no per-expert batches, no gathers).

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
from flash_ros.jit import clip, maximum, minimum, njit
from flash_ros.profiles.layout import (
    HORIZONS,
    N_EXPERTS,
    N_FEATURES,
    READABLE_LAYOUTS,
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
        # fold the input normalisation into the first layer (float64); it reads the expert's columns only
        self._cols = cols
        self._w1 = self.w1.astype(np.float64) / self.x_std.astype(np.float64)[:, None]
        self._b1 = self.b1.astype(np.float64) - (self.x_mean.astype(np.float64) / self.x_std) @ self.w1
        self._w2, self._b2 = self.w2.astype(np.float64), self.b2.astype(np.float64)
        self._w3, self._b3 = self.w3.astype(np.float64), self.b3.astype(np.float64)
        self._ym, self._ys = self.y_mean.astype(np.float64), self.y_std.astype(np.float64)
        #: 1: the network predicts the residual over CV (the default), 0: the distances themselves (an ablation)
        self._cv = 1.0 if self.card.get('residual_over_cv', True) else 0.0
        self._pack = _pack([self])

    def raw_head(self, x: np.ndarray) -> np.ndarray:
        """Network output (n, 10) in normalised residual units for raw feature rows (n, N_FEATURES)."""
        return _run(self._pack, x, np.zeros(len(x), np.int64), decode=False)[0]

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (n, 5) of the distance along the path at 1..5 s [m, m^2]."""
        return _run(self._pack, x, np.zeros(len(x), np.int64), decode=True)[1:]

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


def _pack(experts: list[Expert]) -> tuple:
    """The kernel's view of a list of experts: first-layer rows of all experts stacked with their feature columns
    (`ptr[e]:ptr[e + 1]` are expert e's), the other layers and the decoding constants stacked per expert, hidden
    layers zero-padded to the widest (a padded unit is 0 after the ReLU and adds nothing)."""
    h1 = max(e._w1.shape[1] for e in experts)
    h2 = max(e._w2.shape[1] for e in experts)
    k = len(experts)
    ptr = np.zeros(k + 1, np.int64)
    ptr[1:] = np.cumsum([e._cols.size for e in experts])
    cols = np.concatenate([e._cols for e in experts]).astype(np.int64)
    w1 = np.zeros((ptr[-1], h1))
    b1, w2, b2 = np.zeros((k, h1)), np.zeros((k, h1, h2)), np.zeros((k, h2))
    w3, b3 = np.zeros((k, h2, 10)), np.zeros((k, 10))
    for i, e in enumerate(experts):
        a, b = e._w1.shape[1], e._w2.shape[1]
        w1[ptr[i]:ptr[i + 1], :a] = e._w1
        b1[i, :a], w2[i, :a, :b], b2[i, :b], w3[i, :b], b3[i] = e._b1, e._w2, e._b2, e._w3, e._b3
    ym, ys = np.stack([e._ym for e in experts]), np.stack([e._ys for e in experts])
    return ptr, cols, w1, b1, w2, b2, w3, b3, ym, ys, np.array([e._cv for e in experts])


def _run(pack: tuple, x: np.ndarray, expert: np.ndarray, decode: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Network output (m, 10) of each row's expert and, if `decode`, the mean and variance (m, 5)."""
    x = np.ascontiguousarray(x)
    if x.ndim != 2 or x.shape[1] != N_FEATURES:
        raise ValueError(f'expert feature rows must be (n, {N_FEATURES}), got {x.shape}')
    if x.dtype != np.float32:
        x = x.astype(np.float64, copy=False)
    m = len(x)
    out, mean, var = np.empty((m, 10)), np.empty((m, 5)), np.empty((m, 5))
    _experts_kernel(x, np.ascontiguousarray(expert, np.int64), *pack, decode, out, mean, var)
    return out, mean, var


_HI = 0.5 * MAX_ACCEL * HORIZONS ** 2


@njit
def _experts_kernel(x, expert, ptr, cols, w1, b1, w2, b2, w3, b3, ym, ys, cv, decode, out, mean, var):
    """Each row through its expert's MLP (two ReLU layers and the MDN head) into `out`; then, if `decode`, the
    outputs (normalised residuals over CV; `cv` 0 where they are the distances) to mean and variance.

    The layers accumulate one input at a time over all units (vectorises without reassociation); inputs that are
    exactly 0 (absent features, units cut by the ReLU) are skipped. A row equal to the one before it (same expert,
    same features: an agent's goals that share their lane and neighbours, ~20 % of a frame's rows) copies its
    results. Decoding: sd = y_std exp(clip(s, LOG_SD_RANGE)),
    the mean inside the physical envelope (MAX_ACCEL, MAX_DECEL) and, since a vehicle does not reverse on a
    highway, non-decreasing.
    """
    h1, h2 = w1.shape[1], w2.shape[2]
    a1, a2 = np.empty(h1), np.empty(h2)
    lo_sd, hi_sd = LOG_SD_RANGE
    nf = x.shape[1]
    for i in range(x.shape[0]):
        e = expert[i]
        if i > 0 and e == expert[i - 1]:
            same = True
            for c in range(nf):
                if x[i, c] != x[i - 1, c]:
                    same = False
                    break
            if same:
                out[i] = out[i - 1]
                mean[i] = mean[i - 1]
                var[i] = var[i - 1]
                continue
        a1[:] = 0.0
        for q in range(ptr[e], ptr[e + 1]):
            v = np.float64(x[i, cols[q]])
            if v != 0.0:
                for u in range(h1):
                    a1[u] += v * w1[q, u]
        for u in range(h1):
            a1[u] = maximum(a1[u] + b1[e, u], 0.0)
        a2[:] = 0.0
        for q in range(h1):
            v = a1[q]
            if v != 0.0:
                for u in range(h2):
                    a2[u] += v * w2[e, q, u]
        for u in range(h2):
            a2[u] = maximum(a2[u] + b2[e, u], 0.0)
        for u in range(10):
            out[i, u] = 0.0
        for q in range(h2):
            v = a2[q]
            if v != 0.0:
                for u in range(10):
                    out[i, u] += v * w3[e, q, u]
        for u in range(10):
            out[i, u] += b3[e, u]
        if not decode:
            continue
        speed = maximum(np.float64(x[i, 0]), 0.0)
        run = 0.0
        for k in range(5):
            t = HORIZONS[k]
            d = cv[e] * speed * t + ym[e, k] + ys[e, k] * out[i, k]
            t_stop = minimum(t, speed / MAX_DECEL)
            d = clip(d, speed * t_stop - 0.5 * MAX_DECEL * (t_stop * t_stop), speed * t + _HI[k])
            run = d if k == 0 else maximum(run, d)
            mean[i, k] = run
            sd = ys[e, k] * np.exp(clip(out[i, 5 + k], lo_sd, hi_sd))
            var[i, k] = sd * sd


_WARMED = False


def warm_kernels() -> None:
    """Compile (or load from the cache) the experts' kernel for float32 (the node) and float64 feature rows; once
    per process, at the first ProfileModel (so at a Predictor's construction, not in its first step)."""
    global _WARMED
    if _WARMED:
        return
    _WARMED = True
    e = Expert(0, np.zeros((5, 2), np.float32), np.zeros(2, np.float32), np.zeros((2, 2), np.float32),
               np.zeros(2, np.float32), np.zeros((2, 10), np.float32), np.zeros(10, np.float32),
               np.zeros(5, np.float32), np.ones(5, np.float32), np.zeros(5, np.float32), np.ones(5, np.float32))
    for dt in (np.float32, np.float64):
        e.predict(np.ones((1, N_FEATURES), dt))


class ProfileModel:
    """The 20 experts plus the fitted baselines; `predict` routes each row to its expert."""

    def __init__(self, experts: list[Expert], baselines: Baselines, source: str = '<memory>') -> None:
        if len(experts) != N_EXPERTS or [e.index for e in experts] != list(range(N_EXPERTS)):
            raise ModelError(f'{source}: need experts 0..{N_EXPERTS - 1} in order, got {[e.index for e in experts]}')
        self.experts = experts
        self.baselines = baselines
        self.source = source
        self._pack = _pack(experts)
        warm_kernels()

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
        """Mean and variance (m, 5) of the distance along the path at 1..5 s, every row by its expert."""
        m = len(inputs)
        x = np.asarray(inputs.x)
        if x.shape != (m, N_FEATURES):
            raise ValueError(f'ProfileModel.predict: x must be ({m}, {N_FEATURES}), got {x.shape}')
        if m == 0:
            return np.empty((0, 5)), np.empty((0, 5))
        expert = np.asarray(inputs.expert)
        if expert.min() < 0 or expert.max() >= N_EXPERTS:
            raise ValueError(f'ProfileModel.predict: expert indices must be in 0..{N_EXPERTS - 1}')
        return _run(self._pack, x, expert, decode=True)[1:]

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
    if layout not in READABLE_LAYOUTS:
        raise ModelError(f'{card_path}: trained for feature layout {layout}, this code reads layouts '
                         f'{", ".join(map(str, READABLE_LAYOUTS))} (profiles.layout.READABLE_LAYOUTS): retrain with '
                         f'`train`')
    try:
        return Expert(index, **arrays, card=card)
    except ValueError as exc:
        raise ModelError(f'{path}: {exc}') from None
