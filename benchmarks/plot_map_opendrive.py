"""Picture of issue 18: a user-style OpenDRIVE map with goals and predicted trajectories.

    .venv/bin/python benchmarks/plot_map_opendrive.py [--out docs/img/map_fork.png]

The map is the fork of `test/map_builders.py` (scenariogeneration): a 3-lane road forking in a junction
into the through road and a 1-lane ramp, every lane typed 'driving' (EXIT comes from the topology);
simulated vehicles driven along lane centres at 20 m/s for 3 s through the real Predictor (bundled
experts). Drawn: lanes, each vehicle's goal paths
(thin, coloured by goal type) and its predicted trajectories (line width by posterior), the most likely
5-s point as a dot. Data: synthetic (no NGSIM).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

import map_builders as mb  # noqa: E402
from test_map_opendrive import drive, through_chain  # noqa: E402

from flash_ros.cli.draw_map import GOAL_COLOURS, lane_polygon  # noqa: E402
from flash_ros.config import GoalConfig  # noqa: E402
from flash_ros.frame import AgentState, GoalType  # noqa: E402
from flash_ros.map.goals import extract_goals  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--out', type=Path, default=ROOT / 'docs' / 'img' / 'map_fork.png')
    args = p.parse_args()
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from flash_ros.profiles.experts import ProfileModel

    with tempfile.TemporaryDirectory() as tmp:
        path = mb.fork(Path(tmp))
        from flash_ros.map.roadmap import RoadMap
        rm = RoadMap.load(path)
        key = {(ln.road, ln.odr_id): ln.index for ln in rm.lanes}
        vehicles = [(through_chain(rm, key[('1', -1)]), 150.0), (through_chain(rm, key[('1', -2)]), 175.0),
                    ([key[('1', -3)], key[('102', -1)], key[('3', -1)]], 185.0),
                    ([key[('1', -3)], key[('102', -1)], key[('3', -1)]], 255.0)]
        pred, rm, out, routes, fallbacks, _ = drive(path, ProfileModel.load(None), vehicles)
    fig, ax = plt.subplots(figsize=(13, 5.2))
    for ln in rm.lanes:
        ax.add_patch(Polygon(lane_polygon(rm, ln.index), closed=True, fc='#dddddd', ec='#999999', lw=0.5))
    table = out.table
    for vid in np.unique(table['id']):
        rows = table[table['id'] == vid]
        for gid in np.unique(rows['goal']):
            g = rows[rows['goal'] == gid]
            prob = float(g['probability'][0])
            c = GOAL_COLOURS[GoalType(int(g['goal_type'][0]))]
            gx, gy = rm.to_local(g['x'].astype(float), g['y'].astype(float))
            ax.plot(gx, gy, color=c, lw=0.6 + 5.0 * prob, alpha=0.85, solid_capstyle='round')
        best = out.most_likely()
        b = best[best['id'] == vid]
        bx, by = rm.to_local(float(b['x'][-1]), float(b['y'][-1]))
        ax.plot(bx, by, 'o', color='k', ms=4)
    # goal paths of the vehicle before the fork on the right lane (EXIT and FOLLOW_LANE)
    lane = key[('1', -3)]
    pt, h = rm.point_at(np.array([lane]), np.array([185.0 - 40.0]))
    ag = AgentState(id=np.array([99], np.uint32), x=pt[:, 0], y=pt[:, 1], yaw=h, speed=np.array([20.0]),
                    accel=np.zeros(1), length=np.array([4.5]), width=np.array([1.8]), cls=np.array([2], np.uint8),
                    lane=np.array([lane]))
    gs = extract_goals(rm, ag, GoalConfig())
    for path_xy, gtype in zip(gs.path, gs.goal_type, strict=True):
        ax.plot(path_xy[:160, 0], path_xy[:160, 1], '--', color=GOAL_COLOURS[GoalType(int(gtype))], lw=0.8)
    for t, c in GOAL_COLOURS.items():
        ax.plot([], [], color=c, lw=2, label=t.name)
    ax.legend(loc='lower left', fontsize=8, ncol=3)
    ax.set_aspect('equal')
    ax.set_xlim(80, 440)
    ax.set_ylim(-75, 10)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title('Fork through a junction (all lanes typed driving): predicted trajectories (width = posterior), '
                 'most likely 5-s point (dot);\ndashed: goal paths of a vehicle on the right lane 40 m before the '
                 'fork (FOLLOW_LANE, FOLLOW_OFFSET if off-centre, CHANGE_LEFT, EXIT)', fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f'{args.out}: {len(np.unique(table["id"]))} vehicles, fallbacks per frame max {max(fallbacks)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
