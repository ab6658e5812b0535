"""Training of one motion-profile expert (torch) and fitting of the CV / DA baselines.

Only the `train` tool imports this module (and so torch); inference is numpy
(`experts.py`). The loss is the MDN negative log-likelihood of the paper: a mixture of
M diagonal Gaussians over the 5 horizons (the shipped experts: M = 1, i.e. the sum over
the horizons of a 1-D Gaussian NLL), on the normalised residual over constant velocity.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from flash_ros.profiles.experts import (
    LOG_SD_RANGE,
    MAX_COMPONENTS,
    MAX_DEPTH,
    Baselines,
    Expert,
    cv_mean,
    da_mean,
    gaussian_nll,
    head_width,
)
from flash_ros.profiles.layout import EXPERTS, FEATURE_LAYOUT, HORIZONS, TREND_COLUMNS, card_columns, feature_names

#: Hidden layer widths of the shipped experts (the paper's).
HIDDEN = (64, 32)
#: Grid of decay times [s] searched for the DA baseline.
DA_TAU_GRID = np.round(np.concatenate([np.arange(0.25, 3.0, 0.25), np.arange(3.0, 10.01, 0.5)]), 3)
#: Normalisation sd floor (a constant column, e.g. class code 2 everywhere, must not divide by 0).
SD_FLOOR = 1e-3


@dataclass
class TrainSettings:
    batch: int
    epochs: int
    lr: float = 1e-3
    seed: int = 0
    #: The networks learn the residual over constant velocity (default); False = the distances themselves (the
    #: paper's target; an ablation, `train --target distance`).
    residual: bool = True
    #: None: each expert reads the speed level as its spec says (`ExpertSpec.reads_speed_level`); True: every
    #: expert reads it (the ablation `train --speed-level`).
    speed_level: bool | None = None
    #: The context-free expert reads the stream-trend block (`layout.TREND_FIELDS`) and, in `train_collection`, learns
    #: from every sample once more as if no one were in view (`expert_rows`; `train --stream-trend`).
    stream_trend: bool = False
    #: Widths of the 1..MAX_DEPTH hidden ReLU layers.
    hidden: tuple[int, ...] = HIDDEN
    #: Mixture components M of the MDN head (1..MAX_COMPONENTS; 1: the paper's single Gaussian).
    components: int = 1

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)
        if not (1 <= len(self.hidden) <= MAX_DEPTH and all(isinstance(h, int) and h > 0 for h in self.hidden)):
            raise ValueError(f'TrainSettings.hidden: 1..{MAX_DEPTH} positive integer widths, got {self.hidden!r}')
        if not (isinstance(self.components, int) and 1 <= self.components <= MAX_COMPONENTS):
            raise ValueError(f'TrainSettings.components: 1..{MAX_COMPONENTS}, got {self.components!r}')


class MDN(nn.Module):
    """Fully connected ReLU layers (`hidden`, default 64 and 32 units) and an MDN head of `components` diagonal
    Gaussians over 5 outputs: per component 5 means and 5 log-sds, then the M mixing logits if M > 1."""

    def __init__(self, n_in: int, *, hidden: tuple[int, ...] = HIDDEN, components: int = 1) -> None:
        super().__init__()
        layers, prev = [], n_in
        for h in hidden:
            layers += [nn.Linear(prev, h), nn.ReLU()]
            prev = h
        self.net = nn.Sequential(*layers, nn.Linear(prev, head_width(components)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def mdn_nll(out: torch.Tensor, y: torch.Tensor, *, components: int = 1) -> torch.Tensor:
    """Mean over samples of -log p(y) under the head's mixture of diagonal Gaussians (normalised units).

    M = 1: -log N(y; mu, diag sd^2), the sum over the 5 outputs of 1-D Gaussian NLLs. M > 1:
    -logsumexp_m (log pi_m + log N(y; mu_m, diag sd_m^2)), pi = softmax of the logits.
    """
    if out.shape[-1] != head_width(components):
        raise ValueError(f'mdn_nll: M = {components} needs {head_width(components)} outputs, got {out.shape[-1]}')
    if components == 1:
        mu, log_sd = out[:, :5], out[:, 5:].clamp(*LOG_SD_RANGE)
        z = (y - mu) * torch.exp(-log_sd)
        return (0.5 * z * z + log_sd + 0.5 * math.log(2 * math.pi)).sum(dim=1).mean()
    m = components
    comp = out[:, :10 * m].reshape(-1, m, 10)
    mu, log_sd = comp[:, :, :5], comp[:, :, 5:].clamp(*LOG_SD_RANGE)
    z = (y[:, None, :] - mu) * torch.exp(-log_sd)
    log_n = -(0.5 * z * z + log_sd + 0.5 * math.log(2 * math.pi)).sum(dim=2)  # (n, M)
    log_pi = torch.log_softmax(out[:, 10 * m:], dim=1)
    return -torch.logsumexp(log_pi + log_n, dim=1).mean()


def residual(x: np.ndarray, dist: np.ndarray, over_cv: bool = True) -> np.ndarray:
    """Target of the network: distance minus the constant-velocity distance [m] (the distance if not `over_cv`)."""
    if not over_cv:
        return np.asarray(dist, np.float64)
    return dist - np.maximum(x[:, 0].astype(np.float64), 0.0)[:, None] * HORIZONS


def fit_expert(index: int, x: np.ndarray, dist: np.ndarray, x_val: np.ndarray, dist_val: np.ndarray,
               settings: TrainSettings, progress=None) -> Expert:
    """Train expert `index` on raw feature rows (n, N_FEATURES) and distances (n, 5).

    The weights of the epoch with the lowest validation NLL (of the full mixture) are kept
    (the lowest training NLL if there is no validation data); the card records the data,
    architecture, samples, epochs, validation NLL [nats per sample, metres] and the time taken.
    """
    spec = EXPERTS[index]
    if len(x) == 0:
        raise ValueError(f'expert {index} ({spec.name}): no training samples')
    t0 = time.perf_counter()
    trend = settings.stream_trend and spec.context_free
    cols = spec.input_columns(over_cv=settings.residual, speed_level=settings.speed_level, stream_trend=trend)
    xs = x[:, cols].astype(np.float64)
    r = residual(x, dist, settings.residual)
    x_mean, x_std = xs.mean(axis=0), np.maximum(xs.std(axis=0), SD_FLOOR)
    y_mean, y_std = r.mean(axis=0), np.maximum(r.std(axis=0), SD_FLOOR)

    def prep(xa, ra):
        return (torch.as_tensor(((xa - x_mean) / x_std).astype(np.float32)),
                torch.as_tensor(((ra - y_mean) / y_std).astype(np.float32)))

    xt, yt = prep(xs, r)
    has_val = len(x_val) > 0
    if has_val:
        xv, yv = prep(x_val[:, cols].astype(np.float64), residual(x_val, dist_val, settings.residual))
    torch.manual_seed(settings.seed + index)
    gen = torch.Generator().manual_seed(settings.seed + index)
    m = settings.components
    model = MDN(len(cols), hidden=settings.hidden, components=m)
    # fused Adam: the same update, about 20 % less per-step overhead at batch 32 on a CPU
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr, fused=True)
    n = len(xt)
    log_ys = float(np.log(y_std).sum())  # NLL in metres = normalised NLL + sum log y_std
    best, best_state, history = math.inf, None, []
    for _epoch in range(settings.epochs):
        model.train()
        perm = torch.randperm(n, generator=gen)
        xe, ye = xt[perm], yt[perm]  # one gather per epoch; batches are then cheap slices
        for lo in range(0, n, settings.batch):
            loss = mdn_nll(model(xe[lo:lo + settings.batch]), ye[lo:lo + settings.batch], components=m)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            if has_val:
                v = float(mdn_nll(model(xv), yv, components=m)) + log_ys
            else:
                v = float(mdn_nll(model(xt[:50000]), yt[:50000], components=m)) + log_ys
        history.append(round(v, 4))
        if v < best:
            best, best_state = v, {k: t.clone() for k, t in model.state_dict().items()}
        if progress is not None:
            progress.update(1)
            progress.set_postfix(expert=spec.name, nll=f'{v:.3f}')
    model.load_state_dict(best_state)
    layers = [m for m in model.net if isinstance(m, nn.Linear)]
    w = [lyr.weight.detach().numpy().T.copy() for lyr in layers]
    b = [lyr.bias.detach().numpy().copy() for lyr in layers]
    card = {
        'expert': index, 'name': spec.name, 'family': 'change-lane' if spec.change else 'follow-lane',
        'front_agents': spec.n_front, 'side_agents': spec.n_side,
        'feature_layout': FEATURE_LAYOUT, 'input_names': [feature_names()[c] for c in cols],
        'inputs': len(cols), 'hidden': list(settings.hidden), 'components': m,
        'architecture': f'{"-".join(str(u) for u in (len(cols), *settings.hidden))} ReLU, MDN M={m} diagonal over '
                        '5 distances',
        'target': 'distance travelled along the path at 1..5 s' + (', as residual over constant velocity'
                                                                   if settings.residual else ''),
        'residual_over_cv': bool(settings.residual), 'speed_level': bool(0 in cols), 'stream_trend': trend,
        'train_samples': int(n), 'val_samples': int(len(x_val)), 'epochs': settings.epochs,
        'batch': settings.batch, 'lr': settings.lr, 'optimizer': 'Adam (fused)', 'seed': settings.seed + index,
        'best_epoch': int(np.argmin(history)) + 1,
        'val_nll' if has_val else 'train_nll': round(best, 4), 'nll_per_epoch': history,
        'nll_unit': 'nats per sample, sum over the 5 horizons, distances in metres',
        'train_seconds': round(time.perf_counter() - t0, 2),
    }
    e = Expert(index, w, b, x_mean.astype(np.float32), x_std.astype(np.float32), y_mean.astype(np.float32),
               y_std.astype(np.float32), card, components=m)
    if has_val:  # the mean's error on the validation rows, per horizon [m] (the search table's RMSE)
        mu_v, _ = e.predict(x_val)
        card['val_rmse'] = [round(float(v), 4) for v in np.sqrt(((mu_v - dist_val) ** 2).mean(axis=0))]
    return e


def fit_baselines(speed: np.ndarray, accel: np.ndarray, dist: np.ndarray, card: dict | None = None) -> Baselines:
    """Fit the DA decay time (least squares over all horizons) and both baselines' error variances.

    The uncertainty of each is the paper's: a centred Gaussian of its errors per
    horizon, i.e. var_k = mean(e_k^2) over the given (training) samples.
    """
    if len(speed) == 0:
        raise ValueError('fit_baselines: no samples')
    cv_err = dist - cv_mean(speed)
    sse = [float(((dist - da_mean(speed, accel, tau)) ** 2).sum()) for tau in DA_TAU_GRID]
    tau = float(DA_TAU_GRID[int(np.argmin(sse))])
    da_err = dist - da_mean(speed, accel, tau)
    cv_var = np.maximum((cv_err ** 2).mean(axis=0), 1e-4)
    da_var = np.maximum((da_err ** 2).mean(axis=0), 1e-4)
    meta = dict(card or {})
    meta.update({'samples': int(len(speed)), 'da_tau_grid': [float(t) for t in DA_TAU_GRID],
                 'fit': 'da_tau by least squares over 1..5 s; variances = mean squared error per horizon',
                 'train_nll_cv': round(float(gaussian_nll(dist, cv_mean(speed), cv_var).sum(axis=1).mean()), 4),
                 'train_nll_da': round(float(gaussian_nll(dist, da_mean(speed, accel, tau), da_var)
                                             .sum(axis=1).mean()), 4)})
    return Baselines(cv_var, da_var, tau, meta)


# --------------------------------------------------------------------------- the stream's mean

def stream_means(source: np.ndarray, x: np.ndarray, dist: np.ndarray, change: np.ndarray) -> dict[str, np.ndarray]:
    """Mean residual over CV (5,) [m] of the follow-lane samples of each recording (`source` label).

    It is how much the traffic stream of that recording sped up or slowed down on average
    (congestion dissolving or building over its 15 minutes): a property of the site and the
    hour, not of a vehicle. The context-free expert learns the residuals without it
    (`train_collection`), so its prediction for a vehicle with no one in view carries no
    training recording's mean acceleration (docs/profiles.md, "Decisions").
    """
    r = residual(x, dist)
    out = {}
    for src in np.unique(source):
        m = (source == src) & ~change
        if m.any():
            out[str(src)] = r[m].mean(axis=0)
    return out


def stream_offset(source: np.ndarray, means: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 5) the stream mean of each sample's recording (0 for a recording without one)."""
    out = np.zeros((len(source), 5))
    for src, mu in means.items():
        out[source == src] = mu
    return out


# --------------------------------------------------------------------------- the collection

def expert_mask(spec, change: np.ndarray, n_front: np.ndarray, n_side: np.ndarray) -> np.ndarray:
    """Samples an expert trains on: its own cell plus the cells with more agents (paper's augmentation).

    A sample with more front (side) agents than the expert reads still shows the
    expert's nearest ones in the same columns, so it is a valid sample for it.
    """
    if spec.change:
        return change & (n_front >= spec.n_front) & (n_side >= spec.n_side)
    return ~change & (n_front >= spec.n_front)


def no_one_in_view(x: np.ndarray) -> np.ndarray:
    """Copies of feature rows (n, N_FEATURES) as if no other vehicle were in view: the stream-trend block (flag and
    mean gain) 0, everything else as it is."""
    out = np.array(x, copy=True)
    out[:, TREND_COLUMNS] = 0.0
    return out


def expert_rows(spec, x: np.ndarray, dist: np.ndarray, rows, offset: np.ndarray | None = None, *,
                stream_trend: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Feature rows and target distances that expert `spec` learns from, of the samples `rows` (mask or indices).

    For the context-free expert: the distances less each sample's `offset` (its recording's stream mean,
    `stream_offset`) if given and, with `stream_trend`, every sample twice, as recorded and as if no one were in
    view (`no_one_in_view`), so that "no one in view" and "a steady stream" are different inputs.
    """
    xe, d = x[rows], dist[rows]
    if spec.context_free:
        if offset is not None:
            d = d - offset[rows]
        if stream_trend:
            xe, d = np.concatenate([xe, no_one_in_view(xe)]), np.concatenate([d, d])
    return xe, d


def _fit_task(args):
    index, x, d, xv, dv, settings = args
    torch.set_num_threads(1)
    return fit_expert(index, x, d, xv, dv, settings)


def train_collection(x, dist, change, n_front, n_side, xv, dist_v, change_v, n_front_v, n_side_v,
                     follow: TrainSettings, change_settings: TrainSettings, jobs: int = 1, progress=None,
                     max_val: int = 20000, min_samples: int = 200, offset=None, offset_v=None,
                     context_free_only=None, context_free_only_v=None, family: str | None = None) -> list[Expert]:
    """Train all experts (largest first across `jobs` processes); returns them in index order.

    `family` 'follow' or 'change': the experts of that family only (benchmarks that retrain one family).

    An expert with fewer than `min_samples` samples is not trained: it becomes a copy
    of the nearest expert with fewer agents that was (`widen`), and its card says so.
    `offset` / `offset_v` (n, 5) [m], if given, are subtracted from the distances of the
    context-free expert's samples (`stream_offset`: each recording's stream mean).
    `context_free_only` / `context_free_only_v` (n,) bool, if given, mark samples that only the
    context-free expert learns from (the smoothed copies of the real subset, `train`). The rows of each
    expert are `expert_rows`' (with `follow.stream_trend`, the context-free expert's twice).
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    if family not in (None, 'follow', 'change'):
        raise ValueError(f"train_collection: family {family!r}: give 'follow', 'change' or None")
    specs = [s for s in EXPERTS if family is None or s.change == (family == 'change')]
    tasks, sparse = [], []
    for spec in specs:
        m = expert_mask(spec, change, n_front, n_side)
        mv = expert_mask(spec, change_v, n_front_v, n_side_v)
        if not spec.context_free:
            m = m & ~context_free_only if context_free_only is not None else m
            mv = mv & ~context_free_only_v if context_free_only_v is not None else mv
        if m.sum() < min_samples:
            sparse.append((spec, int(m.sum())))
            continue
        mv = np.flatnonzero(mv)
        if mv.size > max_val:  # evenly spaced: every recording keeps its share of the validation samples
            mv = mv[np.linspace(0, mv.size - 1, max_val).round().astype(np.int64)]
        st = change_settings if spec.change else follow
        xe, d = expert_rows(spec, x, dist, m, offset, stream_trend=st.stream_trend)
        xev, dv = expert_rows(spec, xv, dist_v, mv, offset_v if offset is not None else None,
                              stream_trend=st.stream_trend)
        cost = len(xe) * st.epochs / st.batch
        tasks.append((cost, (spec.index, xe, d, xev, dv, st)))
    tasks.sort(key=lambda t: -t[0])
    out: dict[int, Expert] = {}
    if jobs <= 1:
        for _, args in tasks:
            e = fit_expert(*args)
            out[e.index] = e
            if progress is not None:
                progress.update(1)
                progress.set_postfix(expert=e.card['name'], nll=e.card.get('val_nll'))
    else:
        with ProcessPoolExecutor(jobs, mp_context=mp.get_context('spawn')) as pool:
            futures = [pool.submit(_fit_task, args) for _, args in tasks]
            for f in futures:
                e = f.result()
                out[e.index] = e
                if progress is not None:
                    progress.update(1)
                    progress.set_postfix(expert=e.card['name'], nll=e.card.get('val_nll'))
    for spec, count in sorted(sparse, key=lambda t: (t[0].n_front + t[0].n_side, t[0].index)):
        src = _fallback_source(spec, out)
        out[spec.index] = widen(out[src], spec.index, count)
    return [out[s.index] for s in specs]


def _fallback_source(spec, trained: dict[int, Expert]) -> int:
    """Nearest expert of the same family with fewer side agents first, then fewer front agents."""
    from flash_ros.profiles.layout import expert_index

    for f in range(spec.n_front, -1, -1):
        for s in range(spec.n_side if f == spec.n_front else 3, -1, -1):
            if (f, s) == (spec.n_front, spec.n_side):
                continue
            if spec.change is False and s:
                continue
            i = int(expert_index(spec.change, f, s if spec.change else 0))
            if i in trained and (f <= spec.n_front and s <= spec.n_side):
                return i
    raise ValueError(f'expert {spec.index} ({spec.name}): too few samples and no smaller expert to copy')


def widen(src: Expert, index: int, samples: int) -> Expert:
    """Expert `index` that computes exactly what `src` computes, ignoring its extra columns."""
    cols_src = list(card_columns(src.index, src.card))
    cols = card_columns(index, src.card)
    pos = {c: i for i, c in enumerate(cols_src)}
    w1 = np.zeros((len(cols), src.w1.shape[1]), np.float32)
    x_mean = np.zeros(len(cols), np.float32)
    x_std = np.ones(len(cols), np.float32)
    for i, c in enumerate(cols):
        if c in pos:
            w1[i], x_mean[i], x_std[i] = src.w1[pos[c]], src.x_mean[pos[c]], src.x_std[pos[c]]
    spec = EXPERTS[index]
    card = dict(src.card)
    card.update({'expert': index, 'name': spec.name, 'front_agents': spec.n_front, 'side_agents': spec.n_side,
                 'inputs': len(cols), 'fallback_of': src.index, 'own_samples': samples,
                 'note': f'fewer than the minimum samples: copy of expert {src.index} ({src.card["name"]}), '
                         f'extra columns ignored'})
    return Expert(index, (w1, *src.weights[1:]), src.biases, x_mean, x_std, src.y_mean, src.y_std, card,
                  components=src.components)



# --------------------------------------------------------------------------- randomised search

#: Search space of `train --search` (the paper tunes its hyper-parameters by randomised search), drawn per family
#: (follow-lane, change-lane) except the learning rate (log-uniform, shared): 1..3 hidden layers, each 32, 64 or 128
#: units; 1..3 mixture components; batch size and epochs from these sets. The epochs and batch sizes keep a trial
#: (20 experts, `--jobs 2`) to about 3 minutes on 2 cores even for the largest networks (3 x 128 units, M = 3:
#: about 5 times the default's time per sample); trial 0 is the given settings (by default the shipped ones).
SEARCH_LR = (3e-4, 3e-3)
SEARCH_WIDTHS = (32, 64, 128)
SEARCH_DEPTHS = (1, 2, 3)
SEARCH_COMPONENTS = (1, 2, 3)
SEARCH_FOLLOW_BATCH = (512, 1024, 2048)
SEARCH_FOLLOW_EPOCHS = (3, 5, 7)
SEARCH_CHANGE_BATCH = (32, 64, 128)
SEARCH_CHANGE_EPOCHS = (10, 15, 20)


def sample_settings(rng: np.random.Generator, seed: int) -> tuple[TrainSettings, TrainSettings]:
    """One random (follow, change) pair of settings from the search space."""
    lr = round(float(np.exp(rng.uniform(np.log(SEARCH_LR[0]), np.log(SEARCH_LR[1])))), 6)

    def draw(batches, epochs) -> TrainSettings:
        depth = int(rng.choice(SEARCH_DEPTHS))
        hidden = tuple(int(w) for w in rng.choice(SEARCH_WIDTHS, depth))
        return TrainSettings(int(rng.choice(batches)), int(rng.choice(epochs)), lr, seed, hidden=hidden,
                             components=int(rng.choice(SEARCH_COMPONENTS)))

    follow = draw(SEARCH_FOLLOW_BATCH, SEARCH_FOLLOW_EPOCHS)
    return follow, draw(SEARCH_CHANGE_BATCH, SEARCH_CHANGE_EPOCHS)


def select_per_expert(trials: list[dict]) -> list[Expert]:
    """Per expert, the trial with the lowest validation NLL; its card records every candidate and the choice.

    `trials[k]` = {'trial': k, 'seed', 'follow': TrainSettings, 'change': TrainSettings, 'experts': [Expert],
    'seconds'}. A fallback expert (a copy of a smaller one, `widen`) carries its source's NLL, so it follows the
    source's choice.
    """
    if not trials:
        raise ValueError('select_per_expert: no trials')
    chosen = []
    for i in range(len(EXPERTS)):
        cands = []
        for t in trials:
            e = t['experts'][i]
            st = t['change'] if EXPERTS[i].change else t['follow']
            nll = e.card.get('val_nll', e.card.get('train_nll'))
            cands.append({'trial': t['trial'], 'seed': t['seed'], 'lr': st.lr, 'batch': st.batch, 'epochs': st.epochs,
                          'hidden': list(st.hidden), 'components': st.components, 'val_nll': nll,
                          'best_epoch': e.card.get('best_epoch')})
        best = min(range(len(trials)), key=lambda k: (math.inf if cands[k]['val_nll'] is None
                                                      else cands[k]['val_nll'], k))
        e = trials[best]['experts'][i]
        e.card['search'] = {'method': 'randomised search, chosen per expert on the validation NLL (of its mixture)',
                            'trials': len(trials), 'chosen_trial': trials[best]['trial'], 'candidates': cands}
        chosen.append(e)
    return chosen


def without_side_input(experts: list[Expert]) -> list[Expert]:
    """The experts with the first-layer weights of the side agents' `left` column set to 0 (ablation).

    For experts trained on samples whose `left` column was zeroed (`train --without-side`): that input was constant
    in training, so its weights never moved from their random start and the trained function does not depend on
    them; zeroing them makes the model ignore the column at run time too, where it is +-1.
    """
    from flash_ros.profiles.layout import N_SIDE, SIDE_FIELDS, SIDE_START
    out = []
    for e in experts:
        spec = EXPERTS[e.index]
        cols = list(card_columns(e.index, e.card))
        rows = [cols.index(SIDE_START + j * N_SIDE + SIDE_FIELDS.index('left')) for j in range(spec.n_side)]
        w1 = e.w1.copy()
        w1[rows] = 0.0
        card = dict(e.card, side_input='zeroed (train --without-side)')
        out.append(Expert(e.index, (w1, *e.weights[1:]), e.biases, e.x_mean, e.x_std, e.y_mean, e.y_std, card,
                          components=e.components))
    return out
