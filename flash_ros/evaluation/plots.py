"""PNG figures of an evaluation: RMSE against horizon, runtime breakdown, qualitative scenes.

Matplotlib with the Agg backend (no display on the build machine). Every figure says
which data it shows, because the replica is simulated and the real sets are small.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

COLOURS = {'flash': '#1f77b4', 'cv': '#d62728', 'da': '#2ca02c'}
#: Published RMSE (m) on the full real NGSIM files (BENCHMARK_PROTOCOL.md), for reference lines.
PUBLISHED = {'CV (published, full NGSIM)': [0.76, 1.82, 3.17, 4.80, 6.70],
             'Flash (published, full NGSIM)': [0.51, 1.15, 1.84, 2.64, 3.62]}


def plot_rmse(report: dict, path: str | Path, title: str = '') -> Path:
    """RMSE of the most likely trajectory against horizon, every method, with the published lines."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    h = np.arange(1, 6)
    for m, res in report['methods'].items():
        rmse = np.array([np.nan if v is None else v for v in res['rmse']], float)
        ax.plot(h, rmse, 'o-', color=COLOURS.get(m), label=f'{m} ({report["windows"]} windows)')
    for name, vals in PUBLISHED.items():
        ax.plot(h, vals, ':', color='grey' if 'CV' in name else 'black', lw=1, label=name)
    ax.set_xlabel('horizon [s]')
    ax.set_ylabel('RMSE of the most likely trajectory [m]')
    ax.set_xticks(h)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f'{", ".join(report["data"])}: {report["settings"]["mode"]} mode', fontsize=9)
    return _save(fig, path)


def plot_reliability(report: dict, path: str | Path, title: str = '') -> Path:
    """Reliability of the most likely goal's ellipses: share of truths inside against the nominal level, per horizon."""
    cal = report['calibration']
    levels = np.asarray(cal['levels'], float)
    methods = list(cal['reliability'])
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 4), dpi=110, squeeze=False)
    cmap = plt.get_cmap('viridis')
    for ax, m in zip(axes[0], methods, strict=True):
        rel = np.array([[np.nan if v is None else v for v in row] for row in cal['reliability'][m]], float)
        for h in range(rel.shape[1]):
            ax.plot(levels, rel[:, h], 'o-', ms=3, color=cmap(h / 4.0), label=f'{h + 1} s')
        ax.plot([0, 1], [0, 1], 'k:', lw=1, label='calibrated')
        ax.set_xlabel('nominal level of the ellipse')
        ax.set_ylabel('share of the truth inside')
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.set_title(f'{m}, most likely goal', fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(title or f'{", ".join(report["data"])}: {report["windows"]} windows, {report["settings"]["split"]} '
                 f'split', fontsize=9)
    return _save(fig, path)


def plot_runtime(report: dict, path: str | Path, title: str = '') -> Path:
    """Stacked bar: mean milliseconds per predictor step of each component, per method."""
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    methods = list(report['runtime'])
    comps = sorted({k for m in methods for k in report['runtime'][m]['components_ms_per_step'] if k != 'total'})
    bottom = np.zeros(len(methods))
    for k in comps:
        vals = np.array([report['runtime'][m]['components_ms_per_step'].get(k, 0.0) for m in methods])
        ax.bar(methods, vals, bottom=bottom, label=k)
        bottom += vals
    wall = [report['runtime'][m]['ms_per_step'] for m in methods]
    ax.plot(methods, wall, 'k_', markersize=30, mew=2, label='wall time per step (evaluator)')
    agents = [report['runtime'][m]['agents_per_step'] for m in methods]
    for i, a in enumerate(agents):
        ax.annotate(f'{a:.0f} agents/step', (i, max(bottom[i], wall[i])), ha='center', va='bottom', fontsize=8)
    ax.set_ylabel('ms per frame')
    ax.legend(fontsize=8)
    ax.set_title(title or 'runtime per predictor step (2-core CPU)', fontsize=9)
    return _save(fig, path)


def lateral_acceleration(table: np.ndarray) -> np.ndarray:
    """speed * d(yaw)/dt of each row of a prediction table ordered by (id, goal, t); 0 at a goal's first row."""
    if table.size < 2:
        return np.zeros(table.size)
    same = (table['id'][1:] == table['id'][:-1]) & (table['goal'][1:] == table['goal'][:-1])
    dyaw = np.angle(np.exp(1j * (table['yaw'][1:].astype(float) - table['yaw'][:-1])))
    dt = np.maximum(table['t'][1:].astype(float) - table['t'][:-1], 1e-6)
    lat = np.where(same, table['speed'][1:] * dyaw / dt, 0.0)
    return np.r_[0.0, lat]


def plot_scene(frame, pred, truth: dict[int, np.ndarray], path: str | Path, *, roadmap=None, title: str = '',
               xlim: tuple[float, float] | None = None, annotate_min: float = 0.02) -> Path:
    """One prediction time: lanes, vehicles, every goal's trajectory coloured by lateral acceleration.

    `frame`: the Frame at the prediction time; `pred`: its Predictions (table ordered by
    id, goal, t); `truth`: id -> (k, 2) true future centre positions. Each goal's end is
    annotated with its posterior probability (goals below `annotate_min` are drawn but
    not labelled).
    """
    objs = frame.objects
    table = np.sort(pred.table, order=('id', 'goal', 't'))
    if xlim is None:
        xlim = (float(objs['x'].min()) - 20, float(objs['x'].max()) + 120)
    else:  # only the vehicles inside the window, so that the picture stays readable
        inside = (objs['x'] >= xlim[0]) & (objs['x'] <= xlim[1])
        table = table[np.isin(table['id'], objs['id'][inside])]
        truth = {k: v for k, v in truth.items() if k in set(objs['id'][inside].tolist())}
    span_y = float(objs['y'].max() - objs['y'].min()) + 12.0
    height = float(np.clip(14.0 * span_y / max(xlim[1] - xlim[0], 1.0) + 2.2, 4.0, 9.0))
    fig, ax = plt.subplots(figsize=(16, height), dpi=110)
    if roadmap is not None:
        _draw_lanes(ax, roadmap, xlim)
    for o in objs:
        c, s = np.cos(o['yaw']), np.sin(o['yaw'])
        half = np.array([[o['length'] / 2, o['width'] / 2]])
        corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
        rot = corners @ np.array([[c, s], [-s, c]]) + [o['x'], o['y']]
        ax.add_patch(Polygon(rot, closed=True, fc='#bbbbbb', ec='k', lw=0.5, zorder=3))
    lat = lateral_acceleration(table)
    segs, vals = [], []
    same = (table['id'][1:] == table['id'][:-1]) & (table['goal'][1:] == table['goal'][:-1])
    pts = np.stack([table['x'], table['y']], axis=1)
    segs = np.stack([pts[:-1][same], pts[1:][same]], axis=1)
    vals = np.abs(lat[1:][same])
    lc = LineCollection(segs, cmap='plasma', norm=plt.Normalize(0, max(2.0, float(np.percentile(vals, 99))
                                                                        if vals.size else 2.0)),
                        linewidths=1.4, zorder=4)
    lc.set_array(vals)
    ax.add_collection(lc)
    cb = fig.colorbar(lc, ax=ax, fraction=0.025, pad=0.01)
    cb.set_label('|lateral acceleration| [m/s$^2$]')
    last = np.r_[~same, True]
    for r in table[last]:
        if r['probability'] >= annotate_min and xlim[0] <= r['x'] <= xlim[1]:
            ax.annotate(f'{r["probability"]:.2f}', (r['x'], r['y']), fontsize=7, ha='left', va='center',
                        color='#333333', zorder=6)
    for tr in truth.values():
        if len(tr):
            ax.plot(tr[:, 0], tr[:, 1], '--', color='#00a000', lw=1.0, zorder=5)
    ax.plot([], [], '--', color='#00a000', label='ground truth (5 s)')
    ax.plot([], [], '-', color='#7b2a8f', label='predicted goal trajectories; labels = posterior')
    ax.set_xlim(*xlim)
    ax.set_aspect('equal')
    ax.set_xlabel('x [m] (map frame, along travel)')
    ax.set_ylabel('y [m]')
    ax.legend(loc='upper left', bbox_to_anchor=(0.0, -0.12), ncol=2, fontsize=8, frameon=False)
    shown = len(np.unique(table['id']))
    ax.set_title(title + f'\n{shown} vehicles in view; every goal of each drawn, its end labelled with the posterior',
                 fontsize=9)
    return _save(fig, path)


def _draw_lanes(ax, roadmap, xlim) -> None:
    for lane in roadmap.lanes:
        c = np.asarray(lane.centre, float)
        if c.size == 0 or c[:, 0].max() < xlim[0] - 50 or c[:, 0].min() > xlim[1] + 50:
            continue
        d = np.gradient(c, axis=0)
        n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        w = np.broadcast_to(np.asarray(lane.width, float), (c.shape[0],))[:, None] / 2
        for side in (1, -1):
            b = c + side * n * w
            ax.plot(b[:, 0], b[:, 1], color='#888888', lw=0.6, zorder=1)
        ax.plot(c[:, 0], c[:, 1], color='#dddddd', lw=0.5, ls=(0, (4, 6)), zorder=1)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
