"""The paper's Figure 4 story on a real replica case: goal trajectories coloured by lateral
acceleration, annotated with their posteriors, at several moments before a manoeuvre.

    .venv/bin/python benchmarks/plot_core_figure4.py [--site us101] [--kind exit] [--out docs/img/core_figure4.png]

Data: the committed *simulated replica* sample of ../shared/ngsim (not real NGSIM).
The event is the first one of the requested kind whose true goal is not yet the most
likely 2 s before the lane line is crossed but is at the crossing (the story of an
intention becoming visible), or else the first event of that kind.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import PredictorConfig  # noqa: E402
from flash_ros.data.ngsim import frames, read_ngsim  # noqa: E402
from flash_ros.evaluation.scenarios import judge, manoeuvre_events  # noqa: E402
from flash_ros.frame import GoalType  # noqa: E402
from flash_ros.motion.inference import key_agent  # noqa: E402
from flash_ros.predictor import Predictor  # noqa: E402

SAMPLES = {'us101': 'replica/sample-us101-0750am-0752am.txt.gz', 'i80': 'replica/sample-i80-0400-0401.txt.gz'}
OFFSETS = (-2.0, -1.0, 0.0)  # seconds relative to the moment of the manoeuvre


def snapshots(site: str, kind: str, shared: Path):
    rows = read_ngsim(shared / SAMPLES[site], site=site).rows
    events = [e for e in manoeuvre_events(rows, site) if e.kind == kind]
    if not events:
        raise SystemExit(f'no {kind} event in the {site} sample')
    wanted = {round(e.t + o, 3): (e, o) for e in events for o in OFFSETS}
    snaps: dict[int, dict[float, tuple]] = {}
    p = Predictor(PredictorConfig(site=site))
    for fr in frames(rows):
        pred = p.step(fr)
        hit = wanted.get(round(fr.stamp, 3))
        if hit is None:
            continue
        ev, off = hit
        keys, traj = p.last_trajectories
        sel = key_agent(keys) == ev.vehicle
        j = judge(ev, pred, rows) if off == 0.0 else None
        tab = pred.table[pred.table['id'] == ev.vehicle]
        goals = (keys[sel] & np.uint64(0xFFFFFFFF)).astype(np.uint32)
        prob = np.array([tab['probability'][tab['goal'] == g][0] for g in goals])
        gtype = np.array([tab['goal_type'][tab['goal'] == g][0] for g in goals])
        snaps.setdefault(ev.vehicle, {})[off] = (ev, traj.take(np.flatnonzero(sel)), goals, prob, gtype, j)
    chosen = None
    first_seen = {int(v): float(rows['t'][rows['vehicle'] == v].min()) for v in snaps}
    for vid, s in snaps.items():
        if len(s) < len(OFFSETS) or s[0.0][5] is None:
            continue
        if s[0.0][0].t + OFFSETS[0] - first_seen[vid] < 3.0:  # want a full 3 s history at the first snapshot
            continue
        true_goal = s[0.0][5].true_goal
        early = s[OFFSETS[0]]
        early_best = early[2][np.argmax(early[3])]
        if s[0.0][5].correct and early_best != true_goal:
            chosen = vid
            break
        chosen = chosen or vid
    return rows, snaps[chosen], p.roadmap


def draw_lanes(ax, roadmap, box):
    for ln in roadmap.lanes:
        c = ln.centre
        d = np.gradient(c, axis=0)
        nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
        w = np.broadcast_to(np.asarray(ln.width, float), (len(c),))[:, None] / 2
        for side in (-1, 1):
            b = c + side * w * nrm
            ax.plot(b[:, 0], b[:, 1], color='0.75', lw=0.8, zorder=1)
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--site', default='us101', choices=sorted(SAMPLES))
    ap.add_argument('--kind', default='exit', choices=['exit', 'merge', 'change'])
    ap.add_argument('--shared', type=Path, default=ROOT.parent / 'shared' / 'ngsim')
    ap.add_argument('--out', type=Path, default=ROOT / 'docs' / 'img' / 'core_figure4.png')
    args = ap.parse_args(argv)
    rows, snap, roadmap = snapshots(args.site, args.kind, args.shared)
    ev = snap[0.0][0]
    veh = rows[rows['vehicle'] == ev.vehicle]
    fig, axes = plt.subplots(len(OFFSETS), 1, figsize=(11, 2.6 * len(OFFSETS)), constrained_layout=True)
    norm = plt.Normalize(0.0, 2.0)
    cmap = plt.get_cmap('viridis')
    for ax, off in zip(axes, OFFSETS, strict=True):
        _, traj, goals, prob, gtype, _ = snap[off]
        x0, y0 = traj.x[0, 0], traj.y[0, 0]
        fut_all = veh[(veh['t'] > ev.t + off) & (veh['t'] <= ev.t + off + 5.0)]
        x_end = max(float(traj.x.max()), float(fut_all['x'].max()) if fut_all.size else x0)
        box = (x0 - 25, x_end + 25, y0 - 8, y0 + 8)
        draw_lanes(ax, roadmap, box)
        past = veh[(veh['t'] <= ev.t + off + 1e-6) & (veh['t'] >= ev.t + off - 3.0)]
        fut = veh[(veh['t'] > ev.t + off) & (veh['t'] <= ev.t + off + 5.0)]
        ax.plot(past['x'], past['y'], color='k', lw=1.5, zorder=3, label='observed (3 s)')
        ax.plot(fut['x'], fut['y'], color='k', lw=1.0, ls='--', zorder=3, label='what really happened (5 s)')
        label_y = {}
        for rank, i in enumerate(np.argsort(traj.y[:, -1])):
            label_y[i] = traj.y[i, -1] + (rank - (len(prob) - 1) / 2) * 0.9
        for i in np.argsort(prob):
            pts = np.stack([traj.x[i], traj.y[i]], axis=1)
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            lc = LineCollection(seg, cmap=cmap, norm=norm, linewidths=1.0 + 5.0 * prob[i], zorder=4)
            lc.set_array(np.abs(traj.lat_acc[i, :-1]))
            ax.add_collection(lc)
            name = GoalType(int(gtype[i])).name.lower().replace('_', ' ')
            ax.annotate(f'{name}  p={prob[i]:.2f}', (traj.x[i, -1], traj.y[i, -1]), fontsize=8, zorder=5,
                        xytext=(traj.x[i, -1] + 2.0, label_y[i]), textcoords='data', va='center')
        ax.set_title(f'{off:+.1f} s from the lane-line crossing (vehicle {ev.vehicle}, {ev.kind}, '
                     f'lane {ev.lane_from} -> {ev.lane_to})', fontsize=9)
        ax.set_ylabel('y [m] (stretched)')
    axes[0].legend(loc='upper left', fontsize=7)
    axes[-1].set_xlabel('x [m] (map frame)')
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, label='|lateral acceleration| [m/s$^2$]', shrink=0.6)
    fig.suptitle(f'Flash goal inference on the simulated replica ({args.site}, committed sample): '
                 'line width ~ posterior', fontsize=10)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f'wrote {args.out} (vehicle {ev.vehicle}, {ev.kind} at t={ev.t:.1f})')


if __name__ == '__main__':
    main()
