"""Console script `draw_map`: a site's lanes with one frame of NGSIM vehicles and their goal paths, to PNG.

    draw_map --site us101 --ngsim ../shared/ngsim/replica/sample-us101-0750am-0752am.txt.gz \\
        --frame 900 --out docs/img/map_us101.png

Like the paper's Figure 2: lanes (filled, with their NGSIM Lane_ID and
OpenDRIVE type), dashed centre lines, every vehicle of the frame as its box, and
each vehicle's hypothesised goal paths (coloured by goal type) over the
distance it covers in `--horizon` seconds at its current speed. The road is
long and thin, so it is cut into `--panels` stacked strips drawn at true scale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from flash_ros.cli import given
from flash_ros.config import GoalConfig
from flash_ros.frame import AgentState, GoalType
from flash_ros.map.goals import extract_goals
from flash_ros.map.roadmap import RoadMap

LANE_COLOURS = {'driving': '#d9d9d9', 'HOV': '#d0d8f0', 'entry': '#f3e3c3', 'exit': '#f0d0c8', 'onRamp': '#f7edd5',
                'offRamp': '#f3dcd6'}
GOAL_COLOURS = {GoalType.FOLLOW_LANE: '#1f77b4', GoalType.FOLLOW_OFFSET: '#17becf', GoalType.CHANGE_LEFT: '#2ca02c',
                GoalType.CHANGE_RIGHT: '#9467bd', GoalType.ENTER: '#ff7f0e', GoalType.EXIT: '#d62728'}


def agents_from_rows(rm: RoadMap, r: np.ndarray) -> AgentState:
    """AgentState of NGSIM rows (flash_ros.data.ngsim TRACK_DTYPE) with lanes from the map."""
    return AgentState(id=r['vehicle'].astype(np.uint32), x=r['x'].astype(float), y=r['y'].astype(float),
                      yaw=r['yaw'].astype(float), speed=r['speed'].astype(float), accel=r['accel'].astype(float),
                      length=r['length'].astype(float), width=r['width'].astype(float), cls=r['cls'].astype(np.uint8),
                      lane=rm.lane_at(r['x'], r['y'], r['yaw']))


def lane_polygon(rm: RoadMap, i: int) -> np.ndarray:
    xy, s = rm.centreline(i, spacing=5.0)
    _, h = rm.point_at(np.full(len(s), i), s)
    w = 0.5 * rm.width_at(np.full(len(s), i), s)
    n = np.stack([-np.sin(h), np.cos(h)], axis=1)
    return np.concatenate([xy + w[:, None] * n, (xy - w[:, None] * n)[::-1]])


def draw(rm: RoadMap, rows: np.ndarray | None, out: Path, *, title: str, xmin: float, xmax: float, panels: int,
         horizon: float, cfg: GoalConfig) -> dict:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    polys = [lane_polygon(rm, ln.index) for ln in rm.lanes]
    edges = np.linspace(xmin, xmax, panels + 1)
    span = edges[1] - edges[0]
    yr = []
    for x0, x1 in zip(edges[:-1], edges[1:], strict=True):
        ys = np.concatenate([p[(p[:, 0] >= x0) & (p[:, 0] <= x1), 1] for p in polys])
        yr.append((ys.min() - 3.0, ys.max() + 3.0) if ys.size else (-30.0, 5.0))
    heights = [max(b - a, 15.0) for a, b in yr]
    fig, axes = plt.subplots(panels, 1, figsize=(16, 16 * sum(heights) / span + 0.4 * panels + 0.8), squeeze=False,
                             gridspec_kw={'height_ratios': heights})
    stats = {'agents': 0, 'goals': 0}
    goals = agents = None
    if rows is not None and len(rows):
        agents = agents_from_rows(rm, rows)
        goals = extract_goals(rm, agents, cfg)
        stats = {'agents': len(agents), 'goals': len(goals),
                 'per_type': {GoalType(t).name: int((goals.goal_type == t).sum()) for t in np.unique(goals.goal_type)}}
    for ax, x0, x1, (y0, y1) in zip(axes[:, 0], edges[:-1], edges[1:], yr, strict=True):
        for lane in rm.lanes:
            ax.add_patch(Polygon(polys[lane.index], closed=True, fc=LANE_COLOURS.get(lane.type, '#eeeeee'),
                                 ec='white', lw=0.8, zorder=1))
            c = lane.centre
            ax.plot(c[:, 0], c[:, 1], ls=(0, (4, 4)), color='#888888', lw=0.5, zorder=2)
            # label each lane once per panel, where it is visible
            s_lo, s_hi = np.clip([x0 - c[0, 0] + 8.0, x1 - c[0, 0] - 30.0], 0.0, lane.length)
            if s_hi > s_lo + 5.0:
                p, _ = rm.point_at(np.array([lane.index]), np.array([s_lo]))
                px, py = p[0]
                ax.text(px, py, f'{lane.number} {lane.type}', fontsize=6, va='center', ha='left', color='#444444',
                        zorder=3)
        if goals is not None:
            reach = np.maximum(agents.speed[goals.agent] * horizon, 10.0)
            n_pts = np.minimum((reach / cfg.path_spacing).astype(int) + 1, goals.path.shape[1])
            for t in GoalType:
                sel = np.flatnonzero(goals.goal_type == t)
                for g in sel:
                    p = goals.path[g, :n_pts[g]]
                    ax.plot(p[:, 0], p[:, 1], color=GOAL_COLOURS[t], lw=0.9, alpha=0.8, zorder=4)
            for i in range(len(agents)):
                c, s = np.cos(agents.yaw[i]), np.sin(agents.yaw[i])
                hl, hw = 0.5 * agents.length[i], 0.5 * agents.width[i]
                box = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]) @ np.array([[c, s], [-s, c]])
                box += [agents.x[i], agents.y[i]]
                colour = '#222222' if agents.lane[i] >= 0 else '#ff00ff'
                ax.add_patch(Polygon(box, closed=True, fc=colour, ec='none', zorder=5))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, max(y1, y0 + 15.0))
        ax.set_aspect('equal')
        ax.tick_params(labelsize=7)
        ax.set_ylabel('y [m]', fontsize=8)
    axes[-1, 0].set_xlabel('x [m] (map frame: x = 0.3048 Local_Y, y = -0.3048 Local_X)', fontsize=8)
    handles = [plt.Line2D([], [], color=GOAL_COLOURS[t], lw=2, label=t.name) for t in GoalType]
    axes[0, 0].legend(handles=handles, fontsize=7, ncol=6, loc='lower right', framealpha=0.9)
    axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='draw_map', description=__doc__.splitlines()[0])
    ap.add_argument('--site', choices=['us101', 'i80'], required=True)
    ap.add_argument('--map', type=Path, default=None,
                    help='.xodr (OpenDRIVE) or .osm (Lanelet2) map (default: the bundled map of --site)')
    ap.add_argument('--ngsim', type=Path, default=None, help='NGSIM-format trajectory file (raw or CSV, .gz ok)')
    ap.add_argument('--frame', type=int, default=None, help='Frame_ID to draw (default: the busiest frame)')
    ap.add_argument('--out', type=Path, required=True, help='PNG to write')
    ap.add_argument('--xmin', type=float, default=None, help='left end of the drawing [m] (default: map start)')
    ap.add_argument('--xmax', type=float, default=None, help='right end [m] (default: study area end)')
    ap.add_argument('--panels', type=int, default=3, help='stacked strips the x range is cut into')
    ap.add_argument('--horizon', type=float, default=None,
                    help="vehicles' goal paths drawn over speed x horizon [s] (default 5)")
    args = ap.parse_args(argv)
    if args.ngsim is None and (named := given(args, '--frame', '--horizon')):
        ap.error(f'{named}: choose the vehicles drawn, which only --ngsim FILE gives')
    if args.horizon is None:
        args.horizon = 5.0
    rm = RoadMap.load(args.map) if args.map else RoadMap.for_site(args.site)
    rows = None
    label = 'no vehicles'
    if args.ngsim is not None:
        from flash_ros.data.ngsim import read_ngsim

        if not args.ngsim.is_file():
            print(f'draw_map: NGSIM file not found: {args.ngsim}', file=sys.stderr)
            return 2
        all_rows = read_ngsim(args.ngsim, site=args.site).rows
        frame = args.frame if args.frame is not None else int(np.bincount(all_rows['frame']).argmax())
        rows = all_rows[all_rows['frame'] == frame]
        if not len(rows):
            print(f'draw_map: {args.ngsim} has no rows at frame {frame}', file=sys.stderr)
            return 2
        label = f'{args.ngsim.name}, frame {frame}'
    study_m = {'us101': 2100.0, 'i80': 1650.0}[args.site] * 0.3048
    xmin = args.xmin if args.xmin is not None else float(min(ln.centre[0, 0] for ln in rm.lanes))
    xmax = args.xmax if args.xmax is not None else study_m + 20.0
    stats = draw(rm, rows, args.out, title=f'{args.site}: {Path(rm.source).name}; {label}', xmin=xmin, xmax=xmax,
                 panels=args.panels, horizon=args.horizon, cfg=GoalConfig())
    print(f'wrote {args.out}: {stats}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
