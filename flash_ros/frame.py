"""The tables every layer exchanges: one frame of tracked objects in, weighted trajectories out.

Both are numpy structured arrays so that the codec can map them onto PointCloud2
tables without per-row Python loops, and so that the core, the node and the
evaluator see exactly the same numbers. Positions x, y are float64 (on the wire too): float32
has about 0.5 m resolution at UTM northings; the other fields are float32.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Frame id of the project's map frame (metres, REP-103, x along travel).
MAP_FRAME = 'map'

#: Windows [s] of an agent's mean speeds over its recent past (straight displacement / window):
#: `AgentState.mean_speed` has one column per window; the experts read the speed gains over them.
MEAN_SPEED_WINDOWS = (0.5, 1.0, 2.0)
#: Chord [m] before and after a point over which path curvature is measured: the goal paths' lateral
#: demand (map) and the rollout's road curvature (motion) must agree on it.
CURVATURE_CHORD = 20.0
#: The shipped weights, baselines and covariance scale.
MODELS_DIR = Path(__file__).resolve().parent / 'models'

#: One row per tracked object. Positions are the vehicle centre in the map frame.
OBJECT_DTYPE = np.dtype([
    ('id', '<u4'),
    ('x', '<f8'), ('y', '<f8'), ('z', '<f4'),
    ('yaw', '<f4'),
    ('vx', '<f4'), ('vy', '<f4'),
    ('length', '<f4'), ('width', '<f4'),
    ('class', 'u1'),
])

#: One row per agent x goal x output step. `t` is seconds after the frame stamp.
PREDICTION_DTYPE = np.dtype([
    ('id', '<u4'),
    ('goal', '<u4'),
    ('goal_type', 'u1'),
    ('probability', '<f4'),
    ('t', '<f4'),
    ('x', '<f8'), ('y', '<f8'),
    ('yaw', '<f4'),
    ('speed', '<f4'),
    ('cov_xx', '<f4'), ('cov_xy', '<f4'), ('cov_yy', '<f4'),
])


class GoalType(enum.IntEnum):
    """Hypothesised manoeuvres (paper, "Goal and Path Extraction")."""

    FOLLOW_LANE = 0
    FOLLOW_OFFSET = 1
    CHANGE_LEFT = 2
    CHANGE_RIGHT = 3
    ENTER = 4
    EXIT = 5


class ObjectClass(enum.IntEnum):
    """NGSIM v_Class codes, kept as the wire value of the `class` field."""

    UNKNOWN = 0
    MOTORCYCLE = 1
    CAR = 2
    TRUCK = 3


@dataclass
class Frame:
    """Tracked objects observed at one instant."""

    stamp: float  # seconds (ROS time of the observation)
    objects: np.ndarray  # OBJECT_DTYPE, shape (n,)
    frame_id: str = MAP_FRAME


@dataclass
class Predictions:
    """Weighted trajectories of every agent of one frame."""

    stamp: float
    table: np.ndarray  # PREDICTION_DTYPE, rows ordered by (id, goal, t)
    frame_id: str = MAP_FRAME
    timings_ms: dict[str, float] = field(default_factory=dict)

    def most_likely(self) -> np.ndarray:
        """Rows of the highest-probability goal of each agent (ties: lowest goal id)."""
        return most_likely_rows(self.table)


def empty_objects(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=OBJECT_DTYPE)


def empty_predictions(n: int = 0) -> np.ndarray:
    return np.zeros(n, dtype=PREDICTION_DTYPE)


def most_likely_rows(table: np.ndarray) -> np.ndarray:
    """Select, per agent id, the rows of its most probable goal, vectorised."""
    if table.size == 0:
        return table
    # rank goals per id: highest probability first, then lowest goal id
    order = np.lexsort((table['t'], table['goal'], -table['probability'].astype(np.float64), table['id']))
    ranked = table[order]
    first = np.r_[True, ranked['id'][1:] != ranked['id'][:-1]]
    best_goal = np.repeat(ranked['goal'][first], np.diff(np.r_[np.flatnonzero(first), ranked.size]))
    keep = ranked['goal'] == best_goal
    out = ranked[keep]
    return out[np.lexsort((out['t'], out['id']))]


#: Which modes of each agent an output carries (node parameter publish_modes).
PUBLISH_MODES = ('all', 'top_k', 'most_likely')


def top_modes(table: np.ndarray, steps: int, k: int) -> np.ndarray:
    """The rows of each agent's `k` most probable goals (ties: lower goal id), in the table's (id, goal, t) order.

    `table`: PREDICTION_DTYPE rows by (id, goal, t), `steps` rows per (agent, goal) pair. Probabilities are kept as
    the posterior (not renormalised over the kept modes). Vectorised over pairs; k >= the goal count keeps all.
    """
    if table.size == 0 or k < 1:
        return table[:0]
    grid = table.reshape(-1, steps)
    first = grid[:, 0]
    order = np.lexsort((first['goal'], -first['probability'].astype(np.float64), first['id']))
    ids = first['id'][order]
    start = np.r_[True, ids[1:] != ids[:-1]]
    seg = np.cumsum(start) - 1
    rank = np.arange(ids.size) - np.flatnonzero(start)[seg]
    keep = np.zeros(ids.size, bool)
    keep[order] = rank < k
    return table if keep.all() else grid[keep].reshape(-1)


@dataclass
class AgentState:
    """Per-agent kinematic state the core works on (float64, one entry per agent).

    Built by the predictor from a Frame plus its short per-agent history (the
    acceleration is not on the wire); built by training from NGSIM tracks.
    `lane` is the RoadMap lane index from `RoadMap.lane_at` (-1 off the map).
    `mean_speed` (n, len(layout.MEAN_SPEED_WINDOWS)) is the mean speed over each
    window of the recent past (`core.history.mean_speeds`); None means "no history":
    the motion-profile features then use `speed` for every window.
    """

    id: np.ndarray  # uint32
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray  # heading of the velocity [rad]
    speed: np.ndarray  # [m/s]
    accel: np.ndarray  # longitudinal [m/s^2]
    length: np.ndarray
    width: np.ndarray
    cls: np.ndarray  # uint8 ObjectClass
    lane: np.ndarray  # int64 RoadMap lane index, -1 if off the map
    mean_speed: np.ndarray | None = None  # (n, W) [m/s]

    def __len__(self) -> int:
        return len(self.id)

    def take(self, index) -> AgentState:
        return AgentState(**{k: None if v is None else v[index] for k, v in self.__dict__.items()})


@dataclass
class TargetPaths:
    """m target paths of P uniformly spaced points each, read in place from shared point tables.

    Point j of path i is `points[row[i] + j] + shift[i] * normals[normal_row[i] + j]` where row[i] >= 0 (a run
    of a route table, shifted sideways for FOLLOW_OFFSET goals), else `own[-1 - row[i], j]` (a path of its own).
    Its curvature at point j is `kappa[kappa_row[i] + j]` (None: not known); kernels read a point with
    `flash_ros.jit.path_point`. A frame's paths are never copied whole: the rollout reads the points it visits
    (`dense` builds the (m, P, 2) array, for plots and tests).
    """

    points: np.ndarray  # (N, 2) float64 (shared: never written to)
    normals: np.ndarray  # (N', 2) float64 unit normals of the shift
    own: np.ndarray  # (b, P, 2) float64 paths of their own
    row: np.ndarray  # (m,) int64
    normal_row: np.ndarray  # (m,) int64
    shift: np.ndarray  # (m,) float64, 0 for an unshifted run
    n_points: int  # P
    kappa: np.ndarray | None = None  # (K,) float64
    kappa_row: np.ndarray | None = None  # (m,) int64

    def __len__(self) -> int:
        return len(self.row)

    @staticmethod
    def of_arrays(path: np.ndarray, kappa: np.ndarray | None = None) -> TargetPaths:
        """Paths (m, P, 2) and their curvature (m, P) given as arrays: every path is its own."""
        path = np.ascontiguousarray(path, np.float64)
        m, p = path.shape[0], path.shape[1]
        kap = None if kappa is None else np.ascontiguousarray(kappa, np.float64).reshape(-1)
        zero = np.zeros(m, np.int64)
        return TargetPaths(points=np.zeros((1, 2)), normals=np.zeros((1, 2)), own=path,
                           row=-1 - np.arange(m, dtype=np.int64), normal_row=zero, shift=np.zeros(m), n_points=p,
                           kappa=kap, kappa_row=None if kap is None else np.arange(m, dtype=np.int64) * p)

    def take(self, index) -> TargetPaths:
        """The paths at `index` (the tables are shared, not copied)."""
        return TargetPaths(self.points, self.normals, self.own, self.row[index], self.normal_row[index],
                           self.shift[index], self.n_points, self.kappa,
                           None if self.kappa_row is None else self.kappa_row[index])

    def dense(self) -> np.ndarray:
        """(m, P, 2) points, what the rollout reads (`flash_ros.jit.path_point`)."""
        from flash_ros.jit import dense_paths  # numba, imported where it is used: reading a frame needs none

        out = np.empty((len(self), self.n_points, 2))
        dense_paths(self.points, self.normals, self.own, self.row, self.normal_row, self.shift, out)
        return out

    def dense_kappa(self) -> np.ndarray | None:
        """(m, P) curvature (None: not known)."""
        if self.kappa is None:
            return None
        return self.kappa[self.kappa_row[:, None] + np.arange(self.n_points)]
