"""Feature layout and expert routing of the motion-profile mixture of experts.

One fixed-width feature row per (agent, goal) pair, shared by training and the
node: the ego block, then up to 3 front-agent blocks, then up to 3 side-agent
blocks (paper, "Motion Profile Prediction"), then the stream-trend block. Absent neighbours are zero-filled;
each expert reads only the blocks it was built for, so padding never reaches a
network. Keeping the layout in one small module lets `experts.py` (numpy
inference, no map code) and `features.py` (geometry) agree without importing
each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.frame import MEAN_SPEED_WINDOWS  # noqa: F401 - the ego's mean-speed windows, defined with AgentState

#: Horizons of the predicted distances [s].
HORIZONS = np.array([1.0, 2.0, 3.0, 4.0, 5.0])

#: Ego block: own speed [m/s], longitudinal acceleration [m/s^2], class code (1 moto, 2 car, 3 truck), and its
#: speed gains over the last 0.5, 1 and 2 s [m/s]: the speed now minus the mean speed over that window (straight
#: displacement / window). The fitted speed alone is a noisy estimate of where a real vehicle is going; the three
#: gains tell a network whether the vehicle is in a speed oscillation (docs/profiles.md). They are differences,
#: not levels, so that an expert can read them without the speed level (`ExpertSpec.reads_speed_level`).
EGO_FIELDS = ('speed', 'accel', 'cls', 'speed_gain_0.5s', 'speed_gain_1s', 'speed_gain_2s')
#: Version of the feature layout above; a model trained for another one cannot be loaded.
#: 2: speed gains instead of mean speeds, the context-free expert without the speed level.
#: 3: the stream-trend block appended (columns 0..38 as in layout 2).
FEATURE_LAYOUT = 3
#: Layouts whose experts this code reads: a layout-2 expert reads the columns it was trained on, which layout 3 keeps
#: where they were (it only appends the stream-trend block).
READABLE_LAYOUTS = (2, 3)
#: One front agent ahead in the followed lane: speed, acceleration, class code, bumper-to-bumper gap along the lane [m].
FRONT_FIELDS = ('speed', 'accel', 'cls', 'gap')
#: One side agent in the lane the change goes to: +1 ahead / -1 behind, centre-to-centre distance [m],
#: shortest distance between the two oriented boxes [m], speed, acceleration, class code, and which
#: neighbouring side it is on, +1 left / -1 right of the agent's heading (paper, "Motion Profile Prediction").
SIDE_FIELDS = ('front', 'centre_dist', 'box_dist', 'speed', 'accel', 'cls', 'left')
#: The traffic around the agent (one block per row, after the side blocks): the mean of the 2-s speed gains
#: (`speed_gain_2s` of the ego block) of the other vehicles in view, every agent of the frame within the radius
#: (Euclidean, any lane), and 1 if at least one is in view (else 0, and the mean 0). A causal estimate of whether the
#: stream speeds up or slows down; read only by an expert trained with it (`train --stream-trend`, docs/profiles.md).
TREND_FIELDS = ('gain_2s', 'in_view')

MAX_FRONT = 3
MAX_SIDE = 3
N_EGO = len(EGO_FIELDS)
N_FRONT = len(FRONT_FIELDS)
N_SIDE = len(SIDE_FIELDS)
FRONT_START = N_EGO
SIDE_START = N_EGO + MAX_FRONT * N_FRONT
TREND_START = SIDE_START + MAX_SIDE * N_SIDE
N_TREND = len(TREND_FIELDS)
#: Columns of the stream-trend block.
TREND_COLUMNS = np.arange(TREND_START, TREND_START + N_TREND)
N_FEATURES = TREND_START + N_TREND

#: Experts 0..3: follow-lane family with 0..3 front agents; 4..19: change-lane family, 4 + 4 * front + side.
N_FOLLOW = MAX_FRONT + 1
N_CHANGE = (MAX_FRONT + 1) * (MAX_SIDE + 1)
N_EXPERTS = N_FOLLOW + N_CHANGE


def expert_index(change, n_front, n_side) -> np.ndarray:
    """Expert of each row from its family and its (clipped) counts of front and side agents."""
    change = np.asarray(change, dtype=bool)
    f = np.clip(np.asarray(n_front, dtype=np.int64), 0, MAX_FRONT)
    s = np.clip(np.asarray(n_side, dtype=np.int64), 0, MAX_SIDE)
    return np.where(change, N_FOLLOW + (MAX_SIDE + 1) * f + s, f).astype(np.int64)


@dataclass(frozen=True)
class ExpertSpec:
    """What one expert sees: its family and how many front and side agents."""

    index: int
    change: bool
    n_front: int
    n_side: int

    @property
    def name(self) -> str:
        if self.change:
            return f'change_f{self.n_front}_s{self.n_side}'
        return f'follow_f{self.n_front}'

    @property
    def context_free(self) -> bool:
        """The follow-lane expert without front agents: it sees the vehicle's own motion only."""
        return not self.change and self.n_front == 0

    @property
    def reads_speed_level(self) -> bool:
        """False for the context-free expert: how fast traffic flows is a property of the site and the hour, and
        with no vehicle in view the speed level only carries the training recordings' habits (docs/profiles.md,
        "Decisions"). It still predicts over constant velocity at that speed (column 0)."""
        return not self.context_free

    @property
    def columns(self) -> np.ndarray:
        """Feature columns this expert reads (ego, its front blocks, its side blocks)."""
        return self.input_columns(over_cv=True)

    def input_columns(self, *, over_cv: bool = True, speed_level: bool | None = None,
                      stream_trend: bool = False) -> np.ndarray:
        """`columns` of an expert that predicts the residual over CV (`over_cv`) or, in the distance-target
        ablation, the distances themselves (then every expert needs the speed); `speed_level` True / False
        overrides `reads_speed_level` (the ablation `train --speed-level`); `stream_trend`: the stream-trend block
        too (`TREND_FIELDS`, `train --stream-trend`)."""
        if speed_level is None:
            speed_level = self.reads_speed_level or not over_cv
        cols = list(range(0 if speed_level else 1, N_EGO))
        cols += list(range(FRONT_START, FRONT_START + self.n_front * N_FRONT))
        cols += list(range(SIDE_START, SIDE_START + self.n_side * N_SIDE))
        if stream_trend:
            cols += list(TREND_COLUMNS)
        return np.array(cols, dtype=np.int64)


def card_columns(index: int, card: dict) -> np.ndarray:
    """Feature columns of trained expert `index` as its card describes it (target, speed level, stream trend; a
    card without `stream_trend`, as every layout-2 card, reads no stream-trend column)."""
    return EXPERTS[index].input_columns(over_cv=card.get('residual_over_cv', True),
                                        speed_level=card.get('speed_level'),
                                        stream_trend=bool(card.get('stream_trend', False)))


def expert_spec(index: int) -> ExpertSpec:
    if not 0 <= index < N_EXPERTS:
        raise ValueError(f'expert index must be in 0..{N_EXPERTS - 1}, got {index}')
    if index < N_FOLLOW:
        return ExpertSpec(index, False, index, 0)
    f, s = divmod(index - N_FOLLOW, MAX_SIDE + 1)
    return ExpertSpec(index, True, f, s)


EXPERTS = tuple(expert_spec(i) for i in range(N_EXPERTS))


def feature_names() -> list[str]:
    names = [f'ego.{n}' for n in EGO_FIELDS]
    names += [f'front{j}.{n}' for j in range(MAX_FRONT) for n in FRONT_FIELDS]
    names += [f'side{j}.{n}' for j in range(MAX_SIDE) for n in SIDE_FIELDS]
    names += [f'stream.{n}' for n in TREND_FIELDS]
    return names


@dataclass
class ProfileInputs:
    """Feature rows of every (agent, goal) pair of one frame, and the expert each is routed to.

    `x` holds raw (unnormalised) features in the layout above; `change`, `n_front`
    and `n_side` are the routing facts, `expert` follows from them. Column 0 is the
    ego speed, which the experts also use as the constant-velocity reference.
    """

    x: np.ndarray  # (m, N_FEATURES) float32
    expert: np.ndarray  # (m,) int64, 0..19
    change: np.ndarray  # (m,) bool, change-lane family
    n_front: np.ndarray  # (m,) int64, 0..3
    n_side: np.ndarray  # (m,) int64, 0..3

    def __len__(self) -> int:
        return len(self.expert)

    @property
    def speed(self) -> np.ndarray:
        return self.x[:, 0].astype(np.float64)

    @property
    def accel(self) -> np.ndarray:
        return self.x[:, 1].astype(np.float64)

    def take(self, index) -> ProfileInputs:
        return ProfileInputs(self.x[index], self.expert[index], self.change[index],
                             self.n_front[index], self.n_side[index])

    @staticmethod
    def concat(parts: list[ProfileInputs]) -> ProfileInputs:
        if not parts:
            return empty_inputs()
        return ProfileInputs(*(np.concatenate([getattr(p, k) for p in parts])
                               for k in ('x', 'expert', 'change', 'n_front', 'n_side')))


def empty_inputs(m: int = 0) -> ProfileInputs:
    return ProfileInputs(np.zeros((m, N_FEATURES), np.float32), np.zeros(m, np.int64), np.zeros(m, bool),
                         np.zeros(m, np.int64), np.zeros(m, np.int64))


def class_code(cls) -> np.ndarray:
    """ObjectClass (0 unknown, 1 moto, 2 car, 3 truck) as the feature code; unknown counts as a car."""
    c = np.asarray(cls, dtype=np.int64)
    return np.where((c >= 1) & (c <= 3), c, 2).astype(np.float32)
