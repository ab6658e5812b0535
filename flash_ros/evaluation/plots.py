"""PNG figures of an evaluation: RMSE against horizon, runtime, reliability, agent close-ups, a lane change.

Matplotlib with the Agg backend (no display on the build machine). Every figure says
which data it shows, because the replica is simulated and the real sets are small.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from flash_ros.data.leaders import is_leader  # noqa: E402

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


GOAL_NAMES = {0: 'follow lane', 1: 'follow at offset', 2: 'change left', 3: 'change right', 4: 'enter', 5: 'exit'}
GOAL_COLOURS = {0: '#1f77b4', 1: '#17becf', 2: '#d62728', 3: '#ff7f0e', 4: '#9467bd', 5: '#8c564b'}
#: The close-up's window around the agent, in its own frame at the pictured time [m].
VIEW_X = (-25.0, 170.0)
VIEW_Y = (-10.0, 10.0)


def closeup_figure(views, roadmap=None, title: str = ''):
    """One row per AgentView (closeup.agent_view): the road, neighbours, goals, 95 % ellipses, truth, posterior bars.

    Everything is drawn in the agent's frame at the pictured time (x along its heading, y to its left),
    the lateral axis stretched so that lanes read. Returns the Figure (not saved).
    """
    from matplotlib.patches import Ellipse
    n = len(views)
    fig, axes = plt.subplots(n, 2, figsize=(13, 2.9 * n + 0.6), dpi=110, squeeze=False,
                             gridspec_kw={'width_ratios': [5.2, 1.0]})
    for (ax, bx), v in zip(axes, views, strict=True):
        me = v.frame.objects[v.frame.objects['id'] == v.pick.vehicle][0]
        to = _agent_frame(float(me['x']), float(me['y']), float(v.heading))
        if roadmap is not None:
            _draw_road(ax, roadmap, to, (float(me['x']), float(me['y'])))
        for o in v.frame.objects:
            oid = int(o['id'])
            role = 'agent' if oid == v.pick.vehicle else 'front' if oid in v.front else \
                'side' if oid in v.side else 'other'
            box = _box(o, to)
            if box is None:
                continue
            fc = {'agent': '#1f3b73', 'front': '#bcbd22', 'side': '#e377c2', 'other': '#d0d0d0'}[role]
            ax.add_patch(Polygon(box, closed=True, fc=fc, ec='k', lw=0.5, zorder=3, gid=f'vehicle:{role}',
                                 hatch='////' if is_leader([oid])[0] else None))
            if role != 'other':
                cx, cy = box.mean(axis=0)
                ax.annotate(f'{float(np.hypot(o["vx"], o["vy"])):.1f}', (cx, cy),
                            xytext=(0, -9 if role == 'agent' else 6), textcoords='offset points', ha='center',
                            va='center', fontsize=6.5, zorder=7)
        for goal, gtype, prob in v.goals:
            rows = v.table[v.table['goal'] == goal]
            px, py = to(rows['x'], rows['y'])
            col = GOAL_COLOURS.get(gtype, 'k')
            ax.plot(np.r_[0.0, px], np.r_[0.0, py], '-', color=col, lw=0.8 + 2.2 * prob, alpha=0.9, zorder=4,
                    gid=f'goal:{goal}')
            sec = np.flatnonzero(np.isclose(rows['t'] % 1.0, 0.0, atol=1e-3) & (rows['t'] > 0.5))
            for i in sec:
                w, h, ang = _ellipse(rows[i], to.yaw)
                ax.add_patch(Ellipse((px[i], py[i]), w, h, angle=ang, fc=col, ec=col, alpha=0.12 + 0.25 * prob,
                                     lw=0.6, zorder=4, gid=f'ellipse:{goal}'))
        if len(v.truth):
            tx, ty = to(v.truth[:, 0], v.truth[:, 1])
            ax.plot(np.r_[0.0, tx], np.r_[0.0, ty], '--', color='#00a000', lw=1.3, zorder=6, gid='truth')
            ax.plot(tx[9::10], ty[9::10], 'o', color='#00a000', ms=3, zorder=6)
        ax.set_xlim(VIEW_X[0], _reach(v, to))
        ax.set_ylim(*VIEW_Y)
        ax.set_xlabel('along the heading [m]', fontsize=8)
        ax.set_ylabel('across [m] (stretched)', fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_title(f'{v.pick.kind}: vehicle {v.pick.vehicle}, {len(v.goals)} goals, '
                     f'{len(v.front)} front and {len(v.side)} side agents shaped it', fontsize=9, loc='left')
        labels = [GOAL_NAMES.get(t, str(t)) for _, t, _ in v.goals]
        probs = [p for _, _, p in v.goals]
        y = np.arange(len(v.goals))[::-1]
        bx.barh(y, probs, color=[GOAL_COLOURS.get(t, 'k') for _, t, _ in v.goals], gid='posterior')
        for yi, p in zip(y, probs, strict=True):
            bx.annotate(f'{p:.2f}', (min(p, 1.0), yi), xytext=(3, 0), textcoords='offset points', va='center',
                        fontsize=7)
        bx.set_yticks(y, labels, fontsize=7)
        bx.set_xlim(0, 1.25)
        bx.set_xticks([0, 0.5, 1])
        bx.tick_params(labelsize=7)
        bx.set_title('posterior', fontsize=8)
    handles = [plt.Line2D([], [], color='#00a000', ls='--', label='truth (dots every 1 s)'),
               plt.Line2D([], [], color='#1f77b4', label='a goal\'s trajectory (width: posterior), '
                          '95 % ellipses at 1-5 s'),
               Polygon([[0, 0]], fc='#1f3b73', label='the agent'),
               Polygon([[0, 0]], fc='#bcbd22', label='front agents it saw'),
               Polygon([[0, 0]], fc='#e377c2', label='side agents it saw'),
               Polygon([[0, 0]], fc='#d0d0d0', label='other vehicles (numbers: speed [m/s])'),
               Polygon([[0, 0]], fc='w', ec='k', hatch='////', label='leader reconstructed from Space_Headway')]
    fig.legend(handles=handles, loc='lower center', ncol=4, fontsize=7.5, frameon=False)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.05 + 0.1 / n, 1, 0.97))
    return fig


def posterior_figure(view, title: str = ''):
    """The posterior of each goal type of one lane changer against time, the lane crossing marked (Figure)."""
    fig, ax = plt.subplots(figsize=(8.5, 3.6), dpi=110)
    cross = (view.pick.cross - view.pick.pos) * 0.1  # the crossing relative to the pictured time [s]
    t = view.times - cross
    for k in range(view.by_type.shape[1]):
        p = view.by_type[:, k]
        if p.max() < 0.01:
            continue
        ax.plot(t, p, '-', color=GOAL_COLOURS.get(k, 'k'), lw=1.6, label=GOAL_NAMES.get(k, str(k)), gid=f'type:{k}')
    ax.axvline(0.0, color='k', ls='--', lw=1, gid='crossing')
    ax.annotate('front centre crosses\nthe lane line', (0.0, 0.5), xytext=(4, 0), textcoords='offset points',
                fontsize=7, va='center')
    ax.axvline(-cross, color='grey', ls=':', lw=1)
    ax.set_xlabel('time relative to the lane crossing [s] (after it, "follow lane" is the new lane)')
    ax.set_ylabel('posterior (sum over goals of a type)')
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper left', bbox_to_anchor=(1.01, 1.0))
    ax.set_title(title or f'vehicle {view.pick.vehicle}: posterior over time (dotted: the close-up\'s time)',
                 fontsize=9)
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


class _agent_frame:
    """Map frame -> the agent's frame (origin at its centre, x along its heading)."""

    def __init__(self, x0: float, y0: float, yaw: float):
        self.x0, self.y0, self.yaw = x0, y0, yaw
        self.c, self.s = np.cos(yaw), np.sin(yaw)

    def __call__(self, x, y):
        dx, dy = np.asarray(x, float) - self.x0, np.asarray(y, float) - self.y0
        return dx * self.c + dy * self.s, -dx * self.s + dy * self.c


def _reach(view, to) -> float:
    """Right end of the close-up [m]: past the farthest trajectory point and truth, within VIEW_X."""
    x, _ = to(view.table['x'], view.table['y'])
    far = float(np.max(x)) if x.size else 0.0
    if len(view.truth):
        far = max(far, float(np.max(to(view.truth[:, 0], view.truth[:, 1])[0])))
    return float(np.clip(far + 15.0, 60.0, VIEW_X[1]))


def _box(o, to) -> np.ndarray | None:
    c, s = np.cos(o['yaw']), np.sin(o['yaw'])
    corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.array([[o['length'] / 2, o['width'] / 2]])
    xy = corners @ np.array([[c, s], [-s, c]]) + [o['x'], o['y']]
    bx, by = to(xy[:, 0], xy[:, 1])
    if bx.max() < VIEW_X[0] or bx.min() > VIEW_X[1] or by.max() < VIEW_Y[0] or by.min() > VIEW_Y[1]:
        return None
    return np.stack([bx, by], axis=1)


def _ellipse(row, yaw: float) -> tuple[float, float, float]:
    """Width, height and angle [deg] of the 95 % ellipse of a row's covariance, in the agent's frame."""
    from flash_ros.evaluation.closeup import CHI2_95
    cov = np.array([[row['cov_xx'], row['cov_xy']], [row['cov_xy'], row['cov_yy']]], float)
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]) - yaw)
    return 2 * np.sqrt(CHI2_95 * vals[1]), 2 * np.sqrt(CHI2_95 * vals[0]), float(ang)


def _draw_road(ax, roadmap, to, centre: tuple[float, float]) -> None:
    """Lane edges (grey) and centre lines (dashed) of the lanes near the agent."""
    reach = VIEW_X[1] - VIEW_X[0] + 50.0
    for lane in roadmap.lanes:
        cx, cy = roadmap.to_map(lane.centre[:, 0], lane.centre[:, 1])
        if np.min(np.hypot(cx - centre[0], cy - centre[1])) > reach + lane.length:
            continue
        w = float(np.max(lane.width))
        for off, style in ((0.0, dict(color='#e0e0e0', lw=0.6, ls=(0, (4, 6)))),
                           (w / 2, dict(color='#888888', lw=0.7)), (-w / 2, dict(color='#888888', lw=0.7))):
            p, _ = roadmap.centreline(lane.index, offset=off, spacing=2.0)
            mx, my = roadmap.to_map(p[:, 0], p[:, 1])
            x, y = to(mx, my)
            inside = (x > VIEW_X[0] - 5) & (x < VIEW_X[1] + 5) & (np.abs(y) < VIEW_Y[1] + 5)
            if inside.sum() > 1:
                ax.plot(np.where(inside, x, np.nan), np.where(inside, y, np.nan), zorder=1, gid='lane', **style)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
