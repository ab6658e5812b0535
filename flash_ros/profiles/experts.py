"""The mixture of motion-profile experts (numpy inference) and the CV / DA profile baselines.

Each expert is a small MDN (paper, "Motion Profile Prediction"): 1-3 fully connected ReLU
layers (the shipped weights: 64 and 32 units) and a head with M Gaussian components of
diagonal covariance over the distances travelled along the path at 1..5 s (shipped: M = 1).
The head is, per component, 5 means and 5 log-sds, then M mixing logits when M > 1.

The network predicts the *residual* over constant velocity, normalised per horizon:
`d_k = v k + y_mean_k + y_std_k * mu_k`, `sd_k = y_std_k * exp(s_k)`. This keeps the
target near zero mean for every speed, so a 64-32 network trained for a few epochs
does not spend its capacity learning `v k`. With M > 1 a row's profile is the mixture's
mean and variance per horizon (law of total variance).

Inference is one compiled kernel, not torch: at 10-500 rows a forward pass is a few small
matrix products, where torch's (and numpy's) per-call dispatch dominates (see
benchmarks/bench_profiles_inference.py), and the node then never imports torch. The input
normalisation is folded into each expert's first layer at load time. `_experts_kernel` groups
the rows by expert, runs each group's layers as BLAS products and decodes every row, in one call.

Files of a model folder (all flat, so setup.py's `models/*` ships them):
`expert_XX.npz` (weights `w1`, `b1`, ... per layer, the head last; normalisation; `hidden`
widths and `components` M, absent in files of the fixed 64-32, M = 1 architecture),
`expert_XX.json` (card), `baselines.json` (CV/DA variances and the DA decay time).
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
#: Normalisation arrays of an expert file (the layers are `w1`, `b1`, ... `wL`, `bL`, the head last).
_NORMS = ('x_mean', 'x_std', 'y_mean', 'y_std')
#: Architecture of a weight file without `hidden` / `components` (every file before they were recorded).
LEGACY_HIDDEN = (64, 32)
#: Supported architectures: 1..MAX_DEPTH hidden layers, 1..MAX_COMPONENTS mixture components.
MAX_DEPTH = 3
MAX_COMPONENTS = 3


def head_width(components: int) -> int:
    """Outputs of the MDN head: per component 5 means and 5 log-sds, then the mixing logits if M > 1."""
    return 10 if components == 1 else 11 * components


class ModelError(RuntimeError):
    """A model file is missing, unreadable or inconsistent; the message names the file."""


def weight_file(index: int) -> str:
    return f'expert_{index:02d}.npz'


def card_file(index: int) -> str:
    return f'expert_{index:02d}.json'


@dataclass
class Expert:
    """One trained expert: MLP weights (float32 as stored) and its normalisation.

    `weights[l]` (inputs, units) and `biases[l]` (units,) are layer l; the last is the MDN head,
    (hidden[-1], head_width(components)).
    """

    index: int
    weights: tuple[np.ndarray, ...]  # (F_e, h1), (h1, h2), ..., (h_L, head_width(components))
    biases: tuple[np.ndarray, ...]
    x_mean: np.ndarray  # (F_e,)
    x_std: np.ndarray
    y_mean: np.ndarray  # (5,) residual over CV [m]
    y_std: np.ndarray
    card: dict = field(default_factory=dict)
    components: int = field(default=1, kw_only=True)

    def __post_init__(self) -> None:
        self.weights, self.biases = tuple(self.weights), tuple(self.biases)
        cols = card_columns(self.index, self.card)
        f = len(cols)
        m = self.components
        if not (isinstance(m, int | np.integer) and 1 <= m <= MAX_COMPONENTS):
            raise ValueError(f'expert {self.index}: {m!r} mixture components, supported 1..{MAX_COMPONENTS}')
        self.components = m = int(m)
        depth = len(self.weights) - 1
        if not 1 <= depth <= MAX_DEPTH or len(self.biases) != len(self.weights):
            raise ValueError(f'expert {self.index}: {len(self.weights)} weight and {len(self.biases)} bias arrays, '
                             f'supported: 2..{MAX_DEPTH + 1} of each (1..{MAX_DEPTH} hidden layers and the head)')
        shapes = {'x_mean': (f,), 'x_std': (f,), 'y_mean': (5,), 'y_std': (5,)}
        for name, want in shapes.items():
            if getattr(self, name).shape != want:
                raise ValueError(f'expert {self.index}: {name} has shape {getattr(self, name).shape}, expected {want}')
        for k, w in enumerate(self.weights, 1):
            if w.ndim != 2 or 0 in w.shape:
                raise ValueError(f'expert {self.index}: w{k} has shape {w.shape}, expected (inputs, units)')
        if self.weights[0].shape[0] != f:
            raise ValueError(f'expert {self.index}: w1 has shape {self.weights[0].shape}, expected ({f}, units) for '
                             f'its {f} input columns')
        if any(a.shape[1] != b.shape[0] for a, b in zip(self.weights[:-1], self.weights[1:], strict=True)):
            raise ValueError(f'expert {self.index}: layer sizes do not chain: '
                             + ' '.join(str(w.shape) for w in self.weights))
        for k, (w, bias) in enumerate(zip(self.weights, self.biases, strict=True), 1):
            if bias.shape != w.shape[1:]:
                raise ValueError(f'expert {self.index}: b{k} has shape {bias.shape}, w{k} {w.shape} needs '
                                 f'{w.shape[1:]}')
        if self.weights[-1].shape[1] != head_width(m):
            raise ValueError(f'expert {self.index}: head w{depth + 1} has {self.weights[-1].shape[1]} outputs, '
                             f'M = {m} needs {head_width(m)}')
        if np.any(self.x_std <= 0) or np.any(self.y_std <= 0):
            raise ValueError(f'expert {self.index}: normalisation sd must be positive')
        for name, a in self.arrays().items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f'expert {self.index}: {name} has non-finite values')
        # fold the input normalisation into the first layer (float64); it reads the expert's columns only
        self._cols = cols
        w1, b1 = self.weights[0], self.biases[0]
        first = (w1.astype(np.float64) / self.x_std.astype(np.float64)[:, None],
                 b1.astype(np.float64) - (self.x_mean.astype(np.float64) / self.x_std) @ w1)
        #: (weights, bias) per layer in float64, the normalisation folded into the first
        self._layers = [first] + [(w.astype(np.float64), bias.astype(np.float64))
                                  for w, bias in zip(self.weights[1:], self.biases[1:], strict=True)]
        self._ym, self._ys = self.y_mean.astype(np.float64), self.y_std.astype(np.float64)
        #: 1: the network predicts the residual over CV (the default), 0: the distances themselves (an ablation)
        self._cv = 1.0 if self.card.get('residual_over_cv', True) else 0.0
        self._pack = _pack([self])

    @property
    def w1(self) -> np.ndarray:
        """The first layer's weights (F_e, h1): one row per input column."""
        return self.weights[0]

    @property
    def hidden(self) -> tuple[int, ...]:
        """Widths of the hidden layers."""
        return tuple(int(w.shape[1]) for w in self.weights[:-1])

    def raw_head(self, x: np.ndarray) -> np.ndarray:
        """Network output (n, head_width(M)) in normalised residual units for raw feature rows (n, N_FEATURES)."""
        return _run(self._pack, x, np.zeros(len(x), np.int64), decode=False)[0]

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (n, 5) of the distance along the path at 1..5 s [m, m^2]."""
        return _run(self._pack, x, np.zeros(len(x), np.int64), decode=True)[1:]

    def arrays(self) -> dict[str, np.ndarray]:
        """The float32 arrays of the weight file (`w1`, `b1`, ..., the normalisation)."""
        out = {}
        for k, (w, bias) in enumerate(zip(self.weights, self.biases, strict=True), 1):
            out[f'w{k}'], out[f'b{k}'] = np.asarray(w, np.float32), np.asarray(bias, np.float32)
        out.update({k: np.asarray(getattr(self, k), dtype=np.float32) for k in _NORMS})
        return out

    def file_arrays(self) -> dict[str, np.ndarray]:
        """What `ProfileModel.save` writes: `arrays()` plus the architecture (`hidden` widths, `components`)."""
        return {**self.arrays(), 'hidden': np.asarray(self.hidden, np.int64),
                'components': np.asarray(self.components, np.int64)}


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


def _pack(experts: list[Expert]) -> tuple[int, tuple]:
    """The kernel's view of a list of experts: the widest head, and the kernel's arguments.

    First-layer rows of all experts stacked with their feature columns (`ptr[e]:ptr[e + 1]` are expert e's); the
    further hidden layers (`wm[e, j - 1]` is layer j), the heads and the decoding constants stacked per expert.
    `arch[e]` = depth, mixture components, head outputs, then the width of each hidden layer; `dec[e]` = y_mean (5),
    y_std (5), cv (1: residual over CV). Layers are zero-padded to the widest (a padded unit is 0 after the ReLU and
    adds nothing; the kernel loops over each expert's own units only). Few arrays: each costs the call a little.
    """
    k = len(experts)
    dmax = max(len(e.hidden) for e in experts)
    mid = [w.shape for e in experts for w, _ in e._layers[1:-1]] or [(1, 1)]
    nh = max(head_width(e.components) for e in experts)
    ptr = np.zeros(k + 1, np.int64)
    ptr[1:] = np.cumsum([e._cols.size for e in experts])
    cols = np.concatenate([e._cols for e in experts]).astype(np.int64)
    depth = np.array([len(e.hidden) for e in experts], np.int64)
    width = np.zeros((k, dmax), np.int64)
    # each array padded to its own widest layer (no wider: the weights of 20 experts stay close in memory)
    h1, hl = max(e.hidden[0] for e in experts), max(e.hidden[-1] for e in experts)
    w1, b1 = np.zeros((ptr[-1], h1)), np.zeros((k, h1))
    wm = np.zeros((k, max(dmax - 1, 1), max(r for r, _ in mid), max(c for _, c in mid)))
    bm = np.zeros((k, max(dmax - 1, 1), wm.shape[3]))
    wo, bo = np.zeros((k, hl, nh)), np.zeros((k, nh))
    for i, e in enumerate(experts):
        width[i, :depth[i]] = e.hidden
        (w, bias), *inner, (w_out, b_out) = e._layers
        w1[ptr[i]:ptr[i + 1], :w.shape[1]], b1[i, :bias.size] = w, bias
        for j, (w, bias) in enumerate(inner):
            wm[i, j, :w.shape[0], :w.shape[1]], bm[i, j, :bias.size] = w, bias
        wo[i, :w_out.shape[0], :w_out.shape[1]], bo[i, :b_out.size] = w_out, b_out
    # per expert: depth, components, head outputs, then the hidden widths; the decoding constants y_mean, y_std, cv
    arch = np.concatenate([np.array([[len(e.hidden), e.components, head_width(e.components)] for e in experts]),
                           width], axis=1).astype(np.int64)
    dec = np.array([[*e._ym, *e._ys, e._cv] for e in experts])
    return nh, (ptr, cols, arch, w1, b1, wm, bm, wo, bo, dec)


def _run(pack: tuple, x: np.ndarray, expert: np.ndarray, decode: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Network output (m, widest head) of each row's expert (0 past its own head) and, if `decode`, the mean and
    variance (m, 5)."""
    x = np.ascontiguousarray(x)
    if x.ndim != 2 or x.shape[1] != N_FEATURES:
        raise ValueError(f'expert feature rows must be (n, {N_FEATURES}), got {x.shape}')
    if x.dtype != np.float32:
        x = x.astype(np.float64, copy=False)
    m = len(x)
    heads, args = pack
    out, mean, var = np.empty((m, heads)), np.empty((m, 5)), np.empty((m, 5))
    _experts_kernel(x, np.ascontiguousarray(expert, np.int64), *args, decode, out, mean, var)
    return out, mean, var


_HI = 0.5 * MAX_ACCEL * HORIZONS ** 2


@njit
def _experts_kernel(x, expert, ptr, cols, arch, w1, b1, wm, bm, wo, bo, dec, decode, out, mean, var):
    """Each row through its expert's MLP (its ReLU layers and the MDN head) into `out`; then, if `decode`, the
    outputs (normalised residuals over CV; `dec[e, 10]` (cv) 0 where they are the distances) to mean and variance.

    The rows of each expert go through its layers together, each layer one matrix product (numba's np.dot: BLAS
    dgemm, scipy's; ~2x the kernel that accumulated one input at a time per row, which was bound by its
    accumulators' round trips through memory); the first layer reads only the expert's own columns. A row equal
    to the one before it (same expert, same features: an agent's goals that share their lane and neighbours, ~20 %
    of a frame's rows) copies its results. Decoding: per component sd = y_std exp(clip(s, LOG_SD_RANGE)); with
    M > 1 components of weights pi = softmax(logits) the mixture's mean sum pi_m mu_m and variance
    sum pi_m (sd_m^2 + (mu_m - mean)^2) (law of total variance); the mean inside the physical envelope (MAX_ACCEL,
    MAX_DECEL) and, since a vehicle does not reverse on a highway, non-decreasing.
    """
    m, nf, heads = x.shape[0], x.shape[1], out.shape[1]
    # a row equal to the one before it (same expert, same features) copies its results
    first = np.empty(m, np.bool_)
    for i in range(m):
        same = i > 0 and expert[i] == expert[i - 1]
        if same:
            for c in range(nf):
                if x[i, c] != x[i - 1, c]:
                    same = False
                    break
        first[i] = not same
    order = np.argsort(expert, kind='mergesort')
    rows = order[first[order]]
    # the networks, one expert at a time: its rows' layers as matrix products (BLAS)
    p = 0
    while p < rows.size:
        e = expert[rows[p]]
        q1 = p + 1
        while q1 < rows.size and expert[rows[q1]] == e:
            q1 += 1
        nr = q1 - p
        depth, nh = arch[e, 0], arch[e, 2]
        n = arch[e, 3]
        c0, c1 = ptr[e], ptr[e + 1]
        xe = np.empty((nr, c1 - c0))
        for r in range(nr):
            i = rows[p + r]
            for q in range(c0, c1):
                xe[r, q - c0] = x[i, cols[q]]
        h = np.dot(xe, np.ascontiguousarray(w1[c0:c1, :n]))
        for r in range(nr):
            for u in range(n):
                h[r, u] = maximum(h[r, u] + b1[e, u], 0.0)
        for j in range(1, depth):
            n_in, n = n, arch[e, 3 + j]
            h = np.dot(h, np.ascontiguousarray(wm[e, j - 1, :n_in, :n]))
            for r in range(nr):
                for u in range(n):
                    h[r, u] = maximum(h[r, u] + bm[e, j - 1, u], 0.0)
        o = np.dot(h, np.ascontiguousarray(wo[e, :n, :nh]))
        for r in range(nr):
            i = rows[p + r]
            for u in range(nh):
                out[i, u] = o[r, u] + bo[e, u]
            for u in range(nh, heads):
                out[i, u] = 0.0
        p = q1
    pi = np.empty(arch[:, 1].max())
    lo_sd, hi_sd = LOG_SD_RANGE
    for i in range(m):  # decoding, row by row
        if not first[i]:
            out[i] = out[i - 1]
            mean[i] = mean[i - 1]
            var[i] = var[i - 1]
            continue
        if not decode:
            continue
        e = expert[i]
        mc = arch[e, 1]
        speed = maximum(np.float64(x[i, 0]), 0.0)
        if mc == 1:
            run = 0.0
            for k in range(5):
                d = _envelope(dec[e, 10] * speed * HORIZONS[k] + dec[e, k] + dec[e, 5 + k] * out[i, k], speed, k)
                run = d if k == 0 else maximum(run, d)
                mean[i, k] = run
                sd = dec[e, 5 + k] * np.exp(clip(out[i, 5 + k], lo_sd, hi_sd))
                var[i, k] = sd * sd
            continue
        top = out[i, 10 * mc]
        for c in range(1, mc):
            top = maximum(top, out[i, 10 * mc + c])
        tot = 0.0
        for c in range(mc):
            pi[c] = np.exp(out[i, 10 * mc + c] - top)
            tot += pi[c]
        for c in range(mc):
            pi[c] /= tot
        run = 0.0
        for k in range(5):
            mu = 0.0
            for c in range(mc):
                mu += pi[c] * out[i, 10 * c + k]
            s2 = 0.0
            for c in range(mc):
                sd = np.exp(clip(out[i, 10 * c + 5 + k], lo_sd, hi_sd))
                dm = out[i, 10 * c + k] - mu
                s2 += pi[c] * (sd * sd + dm * dm)
            d = _envelope(dec[e, 10] * speed * HORIZONS[k] + dec[e, k] + dec[e, 5 + k] * mu, speed, k)
            run = d if k == 0 else maximum(run, d)
            mean[i, k] = run
            var[i, k] = dec[e, 5 + k] * dec[e, 5 + k] * s2


@njit(inline='always')
def _envelope(d, speed, k):
    """A distance at horizon k [m] inside the physical envelope: no further than holding +MAX_ACCEL, no shorter
    than braking at MAX_DECEL to a stop."""
    t = HORIZONS[k]
    t_stop = minimum(t, speed / MAX_DECEL)
    return clip(d, speed * t_stop - 0.5 * MAX_DECEL * (t_stop * t_stop), speed * t + _HI[k])


_WARMED = False


def warm_kernels() -> None:
    """Compile (or load from the cache) the experts' kernel for float32 (the node) and float64 feature rows; once
    per process, at the first ProfileModel (so at a Predictor's construction, not in its first step)."""
    global _WARMED
    if _WARMED:
        return
    _WARMED = True
    z = np.float32
    e = Expert(0, (np.zeros((5, 2), z), np.zeros((2, 2), z), np.zeros((2, 10), z)),
               (np.zeros(2, z), np.zeros(2, z), np.zeros(10, z)), np.zeros(5, z), np.ones(5, z), np.zeros(5, z),
               np.ones(5, z))
    for dt in (np.float32, np.float64):
        e.predict(np.ones((1, N_FEATURES), dt))


@dataclass
class Mixture:
    """Each row's predictive mixture over the 5 distances [m]: component weights (m, M), means and variances
    (m, M, 5), M the most components of any expert (an expert with fewer has weight 0 on the others).

    The components are the network's, de-normalised, moved by what the safety net moved the row's mean
    (`_experts_kernel`: the envelope, non-decreasing), so that the mixture's mean is the profile's mean; for
    M = 1 the one component is the profile's mean and variance exactly.
    """

    weight: np.ndarray
    mean: np.ndarray
    var: np.ndarray

    def take(self, rows) -> Mixture:
        return Mixture(self.weight[rows], self.mean[rows], self.var[rows])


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
            np.savez(d / weight_file(e.index), **e.file_arrays())
            (d / card_file(e.index)).write_text(json.dumps(e.card, indent=1) + '\n')
        (d / BASELINES_FILE).write_text(json.dumps(self.baselines.to_json(), indent=1) + '\n')
        _BASELINE_CACHE.pop(d / BASELINES_FILE, None)

    def _rows(self, inputs: ProfileInputs, what: str) -> tuple[np.ndarray, np.ndarray]:
        m = len(inputs)
        x = np.asarray(inputs.x)
        if x.shape != (m, N_FEATURES):
            raise ValueError(f'ProfileModel.{what}: x must be ({m}, {N_FEATURES}), got {x.shape}')
        expert = np.asarray(inputs.expert)
        if m and (expert.min() < 0 or expert.max() >= N_EXPERTS):
            raise ValueError(f'ProfileModel.{what}: expert indices must be in 0..{N_EXPERTS - 1}')
        return x, expert

    def predict(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance (m, 5) of the distance along the path at 1..5 s, every row by its expert."""
        x, expert = self._rows(inputs, 'predict')
        if len(x) == 0:
            return np.empty((0, 5)), np.empty((0, 5))
        return _run(self._pack, x, expert, decode=True)[1:]

    def density(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray, Mixture]:
        """`predict`'s mean and variance (m, 5) and each row's mixture (`Mixture`, for scoring its likelihood)."""
        x, expert = self._rows(inputs, 'density')
        m, mc = len(x), max(e.components for e in self.experts)
        weight, mu, v = np.zeros((m, mc)), np.zeros((m, mc, 5)), np.ones((m, mc, 5))
        if m == 0:
            return np.empty((0, 5)), np.empty((0, 5)), Mixture(weight, mu, v)
        head, mean, var = _run(self._pack, x, expert, decode=True)
        for i in np.unique(expert):
            e, rows = self.experts[i], expert == i
            c = e.components
            if c == 1:
                weight[rows, 0], mu[rows, 0], v[rows, 0] = 1.0, mean[rows], var[rows]
                continue
            h = head[rows]
            logit = h[:, 10 * c:11 * c]
            p = np.exp(logit - logit.max(axis=1, keepdims=True))
            p /= p.sum(axis=1, keepdims=True)
            comp = h[:, :10 * c].reshape(-1, c, 10)
            centre = (p[:, :, None] * comp[:, :, :5]).sum(axis=1)  # the mixture's mean, normalised, unclipped
            weight[rows, :c] = p
            mu[rows, :c] = mean[rows][:, None, :] + e._ys * (comp[:, :, :5] - centre[:, None, :])
            v[rows, :c] = (e._ys * np.exp(np.clip(comp[:, :, 5:], *LOG_SD_RANGE))) ** 2
        return mean, var, Mixture(weight, mu, v)

    def cv(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray]:
        return cv_profile(inputs.speed, self.baselines)

    def da(self, inputs: ProfileInputs) -> tuple[np.ndarray, np.ndarray]:
        return da_profile(inputs.speed, inputs.accel, self.baselines)


def _architecture(arrays: dict[str, np.ndarray], path: Path) -> tuple[tuple[int, ...], int]:
    """Hidden widths and mixture components a weight file declares (LEGACY_HIDDEN, 1 if it declares neither)."""
    if 'hidden' not in arrays and 'components' not in arrays:
        return LEGACY_HIDDEN, 1
    if 'hidden' not in arrays or 'components' not in arrays:
        have, lack = ('hidden', 'components') if 'hidden' in arrays else ('components', 'hidden')
        raise ModelError(f'{path}: expert weight file has `{have}` but not `{lack}`')
    h, c = arrays['hidden'], arrays['components']
    ok = (h.ndim == 1 and 1 <= h.size <= MAX_DEPTH and h.dtype.kind in 'iu' and bool(np.all(h > 0))
          and c.ndim == 0 and c.dtype.kind in 'iu' and 1 <= int(c) <= MAX_COMPONENTS)
    if not ok:
        raise ModelError(f'{path}: unsupported architecture: hidden {h.tolist()} ({h.dtype}), components '
                         f'{c.tolist()} ({c.dtype}); supported: 1..{MAX_DEPTH} hidden layers of positive integer '
                         f'width, 1..{MAX_COMPONENTS} components')
    return tuple(int(u) for u in h), int(c)


def _load_expert(d: Path, index: int) -> Expert:
    path = d / weight_file(index)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ModelError(f'{path}: expert weight file not found (run `train` or set model_dir)') from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ModelError(f'{path}: cannot read expert weight file: {exc}') from None
    hidden, components = _architecture(arrays, path)
    n = len(hidden) + 1
    layers = [f'{p}{k}' for k in range(1, n + 1) for p in 'wb']
    for name in (*layers, *_NORMS):
        if name not in arrays:
            raise ModelError(f'{path}: expert weight file lacks array {name!r} (hidden {list(hidden)}: {n} layers '
                             f'w1, b1 ... w{n}, b{n})')
    extra = sorted(k for k in arrays if k[:1] in 'wb' and k[1:].isdigit() and k not in layers)
    if extra:
        raise ModelError(f'{path}: expert weight file has layers {extra} beyond the {n} of hidden {list(hidden)}')
    card_path = d / card_file(index)
    card = _read_json(card_path, 'expert card')
    layout = card.get('feature_layout', 1) if isinstance(card, dict) else None
    if layout not in READABLE_LAYOUTS:
        raise ModelError(f'{card_path}: trained for feature layout {layout}, this code reads layouts '
                         f'{", ".join(map(str, READABLE_LAYOUTS))} (profiles.layout.READABLE_LAYOUTS): retrain with '
                         f'`train`')
    try:
        e = Expert(index, [arrays[f'w{k}'] for k in range(1, n + 1)], [arrays[f'b{k}'] for k in range(1, n + 1)],
                   *(arrays[k] for k in _NORMS), card=card, components=components)
    except ValueError as exc:
        raise ModelError(f'{path}: {exc}') from None
    if e.hidden != hidden:
        raise ModelError(f'{path}: hidden says {list(hidden)}, the weights have layers of {list(e.hidden)} units')
    for key, have in (('hidden', list(hidden)), ('components', components)):
        if key in card and card[key] != have:
            raise ModelError(f'{card_path}: {key} {card[key]!r}, its weight file {path.name} has {have!r}')
    return e
