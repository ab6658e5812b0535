"""The close-up pictures of `evaluate --plots`: single agents as the predictor saw them, and one lane change over time.

Three kinds of agent are picked from the scene's truth rows (real lanes, real speeds):
- a **lane changer**: its lane (the truth's lane number) changes once between two main lanes,
  with at least `BEFORE` of track before the crossing and `AFTER` after it;
- a **lane keeper**: one main lane over its whole track of at least `BEFORE + AFTER`;
- one **behind a slower leader**: a vehicle 5-60 m ahead within 1.8 m across (same lane on
  these straight highways) that is at least 1 m/s slower, while the follower keeps its lane
  over the next 5 s (not with isolated vehicles: nobody leads them).

Each agent is re-predicted by a `Predictor` of the evaluated configuration, stepped over the
frames from `BEFORE` ahead of the pictured time (state carried on, as the node does), fed
the agent and every vehicle that comes within `features.radius` + 50 m of it on the way,
so it sees the same neighbours, with their full histories, as in the evaluated run. What is
drawn is what that run returned: the goals with their posteriors, the trajectories with 95 %
ellipses every second, the truth, and the front and side agents `features.neighbours` chose.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from flash_ros.config import PredictorConfig
from flash_ros.frame import Frame, GoalType

#: Track before the pictured time / the lane crossing, and after it [frames of 0.1 s].
BEFORE = 80
AFTER = 40
#: Main lanes per site (the US-101 auxiliary / ramp lanes 6-8 and the I-80 on-ramp 7 are not).
MAIN_LANES = {'us101': (1, 2, 3, 4, 5), 'i80': (1, 2, 3, 4, 5, 6)}
#: How much slower [m/s], how far ahead [m] and how far across [m] a leader is.
SLOWER = 1.0
AHEAD = (5.0, 60.0)
ACROSS = 1.8
KINDS = ('lane keeper', 'lane changer', 'behind a slower leader')
#: 95 % of a 2-D normal lies inside the ellipse of squared Mahalanobis radius chi2(2 dof, 0.95).
CHI2_95 = 5.991


@dataclass
class Pick:
    """One pictured agent: vehicle id, its kind, the frame position of the picture and (changers) of the crossing."""

    vehicle: int
    kind: str
    pos: int
    cross: int = -1


@dataclass
class AgentView:
    """What the predictor returned for one agent at the pictured time, in the map frame."""

    pick: Pick
    stamp: float
    frame: Frame  # every vehicle fed to the run at that time
    table: np.ndarray  # PREDICTION_DTYPE rows of the agent, ordered by (goal, t)
    goals: list[tuple[int, int, float]]  # (goal id, goal type, posterior), most likely first
    front: list[int]  # ids of the front agents of any of its goals
    side: list[int]  # ids of the side agents of any of its change goals
    truth: np.ndarray  # (k, 2) true centre positions of the next 5 s
    #: the posterior per goal type at every stepped frame: times [s] relative to the pictured time, (T, 6)
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    by_type: np.ndarray = field(default_factory=lambda: np.zeros((0, len(GoalType))))
    heading: float = 0.0  # direction of the agent's lane at its position (the picture's x axis) [rad]
    scene: str = ''  # name of the scene, stamp of its first frame [s], and the map drawn (set by the caller)
    start: float = 0.0
    roadmap: object = None


def pick_agents(scene, candidates: np.ndarray | None = None, *, isolated: bool = False) -> list[Pick]:
    """One agent of each kind (KINDS order; a kind with no candidate is left out), deterministic.

    `candidates`: vehicle ids that may be picked (the scored ones); None = every truth vehicle.
    """
    rows = scene.rows
    main = np.asarray(MAIN_LANES.get(scene.site, range(1, 10)))
    ids = np.unique(rows['vehicle']) if candidates is None else np.unique(np.asarray(candidates))
    pos_of = {int(f): i for i, f in enumerate(scene.frame_no)}
    keepers, changers = [], []
    for v in ids:
        r = rows[rows['vehicle'] == v]
        if r.size < BEFORE + AFTER + 1:
            continue
        lane = r['lane']
        if np.all(lane == lane[0]) and lane[0] in main:
            keepers.append((-r.size, int(v), int(r['frame'][r.size // 2])))
            continue
        change = np.flatnonzero(lane[1:] != lane[:-1]) + 1
        if change.size != 1:
            continue
        c = int(change[0])
        if c < BEFORE or r.size - c < AFTER or lane[c - 1] not in main or lane[c] not in main \
                or abs(int(lane[c]) - int(lane[c - 1])) != 1:
            continue
        changers.append((-min(c, 2 * BEFORE), int(v), int(r['frame'][c])))
    picks = []
    if keepers:
        _, v, f = min(keepers)
        picks.append(Pick(v, 'lane keeper', pos_of[f]))
    if changers:
        _, v, f = min(changers)
        picks.append(Pick(v, 'lane changer', pos_of[f] - 20, cross=pos_of[f]))  # 2 s before the line
    if not isolated:
        slow = _behind_slower(scene, ids, {p.vehicle for p in picks})
        if slow is not None:
            picks.append(slow)
    order = {k: i for i, k in enumerate(KINDS)}
    return sorted(picks, key=lambda p: order[p.kind])


def _behind_slower(scene, ids: np.ndarray, taken: set[int]) -> Pick | None:
    """The first (by frame, then id) agent with a slower vehicle ahead in its lane that keeps its lane 5 s on."""
    rows = scene.rows
    for pos in range(BEFORE, len(scene.frames) - 50, 10):
        o = scene.frames[pos].objects
        if o.size < 2:
            continue
        speed = np.hypot(o['vx'], o['vy']).astype(float)
        c, s = np.cos(o['yaw'].astype(float)), np.sin(o['yaw'].astype(float))
        dx = o['x'][None, :] - o['x'][:, None]
        dy = o['y'][None, :] - o['y'][:, None]
        lon = dx * c[:, None] + dy * s[:, None]
        lat = -dx * s[:, None] + dy * c[:, None]
        lead = (lon > AHEAD[0]) & (lon < AHEAD[1]) & (np.abs(lat) < ACROSS) \
            & (speed[None, :] < speed[:, None] - SLOWER)
        for i in np.flatnonzero(lead.any(axis=1)):
            v = int(o['id'][i])
            if v in taken or v not in set(ids.tolist()):
                continue
            f = scene.frame_no[pos]
            r = rows[(rows['vehicle'] == v) & (rows['frame'] >= f - BEFORE) & (rows['frame'] <= f + 50)]
            if r.size == BEFORE + 51 and np.all(r['lane'] == r['lane'][0]):
                return Pick(v, 'behind a slower leader', pos)
    return None


def agent_view(scene, pick: Pick, cfg: PredictorConfig | None = None, *, isolated: bool = False,
               roadmap=None, model=None) -> AgentView:
    """Run a Predictor of `cfg` over the frames up to the picture (and, for a changer, AFTER beyond it)."""
    from flash_ros.map import goals as G
    from flash_ros.predictor import Predictor
    from flash_ros.profiles import features
    c = copy.deepcopy(cfg or PredictorConfig())
    c.site = scene.site
    if isolated:
        c.features.in_view = False
    pred = Predictor(c, roadmap=roadmap, model=model)
    lo = max(0, pick.pos - BEFORE)
    hi = min(len(scene.frames) - 1, max(pick.pos, pick.cross + AFTER) if pick.cross >= 0 else pick.pos)
    frames = scene.frames[lo:hi + 1]
    members = members_near(frames, pick.vehicle, c.features.radius + 50.0, isolated)
    times, by_type = [], []
    view = None
    for k, fr in enumerate(frames):
        objs = fr.objects[np.isin(fr.objects['id'], members)]
        out = pred.step(Frame(fr.stamp, objs, fr.frame_id))
        mine = out.table[out.table['id'] == pick.vehicle]
        if mine.size:
            first = mine[mine['t'] == mine['t'].min()]
            row = np.zeros(len(GoalType))
            np.add.at(row, first['goal_type'].astype(int), first['probability'].astype(float))
            times.append(fr.stamp)
            by_type.append(row)
        if lo + k != pick.pos:
            continue
        agents = pred.last_agents
        gs = G.extract_goals(pred.roadmap, agents, c.goals, by_id=True)
        me = int(np.flatnonzero(agents.id == pick.vehicle)[0])
        nb = features.neighbours(agents, gs, pred.roadmap, c.features)
        rows_me = np.asarray(gs.agent) == me
        front = sorted({int(agents.id[j]) for j in nb.front[rows_me][nb.front_valid[rows_me]]})
        side = sorted({int(agents.id[j]) for j in nb.side[rows_me][nb.side_valid[rows_me]]})
        table = np.sort(mine, order=('goal', 't'))
        first = table[table['t'] == table['t'].min()]
        goals = sorted(((int(r['goal']), int(r['goal_type']), float(r['probability'])) for r in first),
                       key=lambda g: (-g[2], g[0]))
        view = AgentView(pick, fr.stamp, Frame(fr.stamp, objs, fr.frame_id), table, goals, front, side,
                         _truth(scene, pick.vehicle, scene.frame_no[pick.pos]),
                         heading=_lane_heading(pred.roadmap, agents, me))
    if view is None:
        raise ValueError(f'agent {pick.vehicle}: no prediction at frame position {pick.pos}')
    view.times = np.asarray(times) - view.stamp
    view.by_type = np.asarray(by_type).reshape(-1, len(GoalType))
    return view


def members_near(frames: list[Frame], vehicle: int, radius: float, isolated: bool) -> np.ndarray:
    """The agent and every vehicle within `radius` of it in any of the frames (all of them fed from the start)."""
    if isolated:
        return np.array([vehicle])
    ids = {vehicle}
    for fr in frames:
        o = fr.objects
        me = o[o['id'] == vehicle]
        if me.size:
            near = np.hypot(o['x'] - me['x'][0], o['y'] - me['y'][0]) <= radius
            ids.update(int(i) for i in o['id'][near])
    return np.array(sorted(ids))


def _lane_heading(roadmap, agents, me: int) -> float:
    """The lane's direction at the agent (its own heading off the map): the heading is noisy when it crawls."""
    lane = int(agents.lane[me])
    if lane < 0:
        return float(agents.yaw[me])
    s, _ = roadmap.frenet(np.array([lane]), agents.x[me:me + 1], agents.y[me:me + 1])
    _, h = roadmap.point_at(np.array([lane]), s)
    return float(np.asarray(h).reshape(-1)[0])


def _truth(scene, vehicle: int, frame: int) -> np.ndarray:
    r = scene.rows
    r = r[(r['vehicle'] == vehicle) & (r['frame'] > frame) & (r['frame'] <= frame + 50)]
    return np.stack([r['x'], r['y']], axis=1)
