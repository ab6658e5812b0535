"""Evaluation of motion-profile predictions: RMSE and MNLL of the distance along the path at 1..5 s.

The analogues of the paper's Figure 3 (RMSE against horizon, follow-lane and
change-lane, against CV and DA) and Tables II-III (per follow-lane model; the 4 x 4
grid of change-lane models), computed on the test split. Every sample is routed to
the expert of the goal its vehicle actually took (see `profile_data`), so these
figures isolate the motion-profile models from goal inference.

- RMSE(h) = sqrt(mean over samples of (d_pred(h) - d_true(h))^2) [m].
- MNLL(h) = mean over samples of -log p(d_true(h)) [nats], p the density of each
  method at horizon h: the expert's mixture (its marginal at h, `mixture_nll`; a
  Gaussian for M = 1), CV/DA's fitted Gaussians; "MNLL" alone is the mean over the
  5 horizons. `joint_mixture_nll` is an expert's NLL of all 5 distances at once, what
  training minimises and the search compares on the validation split.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.learning.samples import Samples
from flash_ros.profiles.experts import Baselines, Mixture, ProfileModel, cv_mean, da_mean, gaussian_nll
from flash_ros.profiles.layout import EXPERTS, MAX_FRONT, MAX_SIDE, N_FOLLOW

METHODS = ('CV', 'DA', 'Flash MoE')


@dataclass
class Scores:
    """Sums behind RMSE and MNLL per method and horizon, so strata merge exactly."""

    n: int
    sq: dict[str, np.ndarray]  # method -> (5,) sum of squared errors
    nll: dict[str, np.ndarray]  # method -> (5,) sum of NLL

    def rmse(self, method: str) -> np.ndarray:
        return np.sqrt(self.sq[method] / self.n) if self.n else np.full(5, np.nan)

    def mnll(self, method: str) -> np.ndarray:
        return self.nll[method] / self.n if self.n else np.full(5, np.nan)


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    top = a.max(axis=axis, keepdims=True)
    return (top + np.log(np.exp(a - top).sum(axis=axis, keepdims=True))).squeeze(axis)


def _log_weight(mix: Mixture) -> np.ndarray:
    w = np.asarray(mix.weight, np.float64)
    return np.where(w > 0, np.log(np.where(w > 0, w, 1.0)), -np.inf)  # log 0 = -inf without a warning


def mixture_nll(y, mix: Mixture) -> np.ndarray:
    """Per-horizon NLL (n, 5) of distances y under each row's mixture at that horizon [nats]:
    -log sum_m w_m N(y_k; mean_mk, var_mk); for one component exactly `gaussian_nll`."""
    lp = _log_weight(mix)[:, :, None] - gaussian_nll(np.asarray(y)[:, None, :], mix.mean, mix.var)
    return -_logsumexp(lp, axis=1)


def joint_mixture_nll(y, mix: Mixture) -> np.ndarray:
    """NLL (n,) of the 5 distances y together under each row's mixture of diagonal Gaussians [nats]:
    -log sum_m w_m prod_k N(y_k; mean_mk, var_mk), the MDN loss (`training.mdn_nll`) in metres."""
    lp = _log_weight(mix) - gaussian_nll(np.asarray(y)[:, None, :], mix.mean, mix.var).sum(axis=2)
    return -_logsumexp(lp, axis=1)


def predictions(model: ProfileModel, samples: Samples, baselines: Baselines | None = None) -> dict[str, tuple]:
    """Per method the mean and variance (n, 5) for the samples, and for the experts each row's mixture
    (`Mixture`), whose density `score` takes."""
    b = baselines or model.baselines
    s, a = samples.inputs.speed, samples.inputs.accel
    cv = cv_mean(s)
    da = da_mean(s, a, b.da_tau)
    return {'CV': (cv, np.broadcast_to(b.cv_var, cv.shape)), 'DA': (da, np.broadcast_to(b.da_var, da.shape)),
            'Flash MoE': model.density(samples.inputs)}


def score(pred: dict[str, tuple], dist: np.ndarray, mask: np.ndarray | None = None) -> Scores:
    """Squared errors of the means and NLL per horizon of each method: (mean, var) a Gaussian, (mean, var,
    Mixture) that mixture."""
    mask = np.ones(len(dist), bool) if mask is None else mask
    sq, nll = {}, {}
    for k, (m, v, *mix) in pred.items():
        sq[k] = ((m[mask] - dist[mask]) ** 2).sum(axis=0)
        if mix:
            nll[k] = mixture_nll(dist[mask], mix[0].take(mask)).sum(axis=0)
        else:
            nll[k] = gaussian_nll(dist[mask], m[mask], v[mask]).sum(axis=0)
    return Scores(int(mask.sum()), sq, nll)


def fmt(v: float, digits: int = 2) -> str:
    return '-' if not np.isfinite(v) else f'{v:.{digits}f}'


def horizon_table(groups: dict[str, Scores], methods=METHODS) -> str:
    """Markdown: RMSE at 1..5 s and MNLL per group and method (Figure 3 analogue)."""
    lines = ['| samples | method | RMSE 1 s | 2 s | 3 s | 4 s | 5 s | MNLL 1 s | 2 s | 3 s | 4 s | 5 s | MNLL |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    for name, sc in groups.items():
        for k in methods:
            r, q = sc.rmse(k), sc.mnll(k)
            best_r = min(sc.rmse(j)[-1] for j in methods)
            r5 = fmt(r[-1])
            r5 = f'**{r5}**' if r[-1] == best_r else r5
            lines.append(f'| {name} (n={sc.n}) | {k} | ' + ' | '.join(fmt(v) for v in r[:4]) + f' | {r5} | '
                         + ' | '.join(fmt(v) for v in q) + f' | {fmt(q.mean())} |')
    return '\n'.join(lines)


def follow_table(pred, samples: Samples) -> tuple[str, dict[int, Scores]]:
    """Markdown per follow-lane model (Table II analogue): samples, RMSE at 5 s and MNLL of each method."""
    inp = samples.inputs
    out = {}
    lines = ['| model | samples | RMSE 5 s CV | DA | Flash | MNLL CV | DA | Flash |',
             '|---|---|---|---|---|---|---|---|']
    for f in range(N_FOLLOW):
        m = ~inp.change & (inp.expert == f)
        sc = score(pred, samples.dist, m)
        out[f] = sc
        lines.append(f'| {EXPERTS[f].name} | {sc.n} | ' + ' | '.join(fmt(sc.rmse(k)[-1]) for k in METHODS) + ' | '
                     + ' | '.join(fmt(sc.mnll(k).mean()) for k in METHODS) + ' |')
    return '\n'.join(lines), out


def change_grid(pred, samples: Samples) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
    """Markdown 4 x 4 grid (Table III analogue): per cell n, RMSE at 5 s of Flash / CV / DA."""
    inp = samples.inputs
    n = np.zeros((MAX_FRONT + 1, MAX_SIDE + 1), int)
    rm = {k: np.full(n.shape, np.nan) for k in METHODS}
    for f in range(MAX_FRONT + 1):
        for s in range(MAX_SIDE + 1):
            m = inp.change & (inp.n_front == f) & (inp.n_side == s)
            sc = score(pred, samples.dist, m)
            n[f, s] = sc.n
            for k in METHODS:
                rm[k][f, s] = sc.rmse(k)[-1]
    lines = ['| front \\ side | ' + ' | '.join(f'{s} side' for s in range(MAX_SIDE + 1)) + ' |',
             '|---|' + '---|' * (MAX_SIDE + 1)]
    for f in range(MAX_FRONT + 1):
        cells = []
        for s in range(MAX_SIDE + 1):
            if n[f, s] == 0:
                cells.append('-')
            else:
                cells.append(f'{fmt(rm["Flash MoE"][f, s])} / {fmt(rm["CV"][f, s])} / {fmt(rm["DA"][f, s])} '
                             f'(n={n[f, s]})')
        lines.append(f'| {f} front | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines), n, rm['Flash MoE'], rm['CV']


def plot_horizons(groups: dict[str, Scores], path, title: str, methods=METHODS) -> None:
    """Figure 3 analogue: RMSE against horizon per group (panels) and method (lines)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.6), squeeze=False)
    h = np.arange(1, 6)
    for ax, (name, sc) in zip(axes[0], groups.items(), strict=True):
        for k in methods:
            style = 'D-' if k.startswith('Flash') else ('o--' if k.startswith('CV') else 's--')
            ax.plot(h, sc.rmse(k), style, label=k, alpha=1.0 if k in METHODS else 0.6)
        ax.set_title(f'{name} (n={sc.n})', fontsize=9)
        ax.set_xlabel('horizon [s]')
        ax.set_ylabel('RMSE of distance [m]')
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_grid(n: np.ndarray, flash: np.ndarray, cv: np.ndarray, path, title: str) -> None:
    """Table III analogue as a heat map: RMSE at 5 s of Flash relative to CV per (front, side) cell."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    ratio = flash / cv
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    im = ax.imshow(ratio, cmap='RdYlGn_r', vmin=0.5, vmax=1.5)
    for f in range(n.shape[0]):
        for s in range(n.shape[1]):
            txt = '-' if n[f, s] == 0 else f'{flash[f, s]:.2f}\n/{cv[f, s]:.2f}\nn={n[f, s]}'
            ax.text(s, f, txt, ha='center', va='center', fontsize=7)
    ax.set_xticks(range(n.shape[1]), [f'{s} side' for s in range(n.shape[1])])
    ax.set_yticks(range(n.shape[0]), [f'{f} front' for f in range(n.shape[0])])
    fig.colorbar(im, ax=ax, label='RMSE 5 s: Flash / CV')
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
