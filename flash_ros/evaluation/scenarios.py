"""Manoeuvre scenarios of NGSIM-format tracks, and how well the goal posterior names them.

A *manoeuvre event* is a Lane_ID change of a vehicle (the front centre crossing a
lane line), classified as
- 'exit': US-101, a move into the auxiliary lane 6 by a vehicle that later takes the
  off-ramp (lane 8);
- 'merge': US-101, a move from lane 6 into lane 5 by a vehicle that came from the
  on-ramp (lane 7); I-80, the move from the acceleration lane 7 into lane 6;
- 'change': any other change between lanes.
The layout transitions that are not lane changes (US-101 7 -> 6 at the end of the
on-ramp, 6 -> 8 at the diverge) are not events.

The *moment of the manoeuvre* is the last frame before the Lane_ID changes: the
vehicle is about half-way across. The *true goal* is the predicted goal whose
trajectory ends up laterally closest to where the vehicle really is 2, 3 and 4 s
later (the replica's roads run along x, so "laterally" is y; predicted positions are
taken from the predictor's own output, so the truth uses the same goals). The
score is the share of events whose true goal has the highest posterior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flash_ros.frame import Predictions

#: Times after the moment [s] at which the lateral position decides the true goal.
TRUTH_TIMES = (2.0, 3.0, 4.0)


@dataclass
class Event:
    vehicle: int
    frame: int  # frame of the moment (last frame in the old lane)
    t: float
    kind: str  # exit | merge | change
    lane_from: int
    lane_to: int


def manoeuvre_events(rows: np.ndarray, site: str, min_hold: float = 1.0) -> list[Event]:
    """Lane changes of every vehicle with the future needed to judge them (TRACK_DTYPE rows, NGSIM lane numbers).

    The old lane must have been held for `min_hold` seconds before the change and the new
    one after it, so measurement noise flicking across a lane line is not a manoeuvre.
    """
    events: list[Event] = []
    key = rows['period'].astype(np.int64) * 1_000_000 + rows['vehicle']
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], key.size]
    need = int(round(max(TRUTH_TIMES) / 0.1))
    hold = int(round(min_hold / 0.1))
    for s, e in zip(starts, ends, strict=True):  # per vehicle; offline analysis, not a hot path
        lane = rows['lane'][s:e].astype(int)
        change = np.flatnonzero(lane[1:] != lane[:-1])
        lanes_seen = set(lane.tolist())
        for c in change:
            a, b = lane[c], lane[c + 1]
            if c + need >= e - s or a <= 0 or b <= 0:
                continue
            if (lane[max(c + 1 - hold, 0):c + 1] != a).any() or (lane[c + 1:c + 1 + hold] != b).any():
                continue
            if site == 'us101':
                if (a, b) in ((7, 6), (6, 8)):
                    continue
                if b == 6 and 8 in lanes_seen:
                    kind = 'exit'
                elif a == 6 and b == 5 and 7 in lanes_seen:
                    kind = 'merge'
                else:
                    kind = 'change'
            else:
                kind = 'merge' if (a, b) == (7, 6) else 'change'
            events.append(Event(int(rows['vehicle'][s]), int(rows['frame'][s + c]), float(rows['t'][s + c]), kind,
                                int(a), int(b)))
    return events


@dataclass
class Judgement:
    event: Event
    true_goal: int
    best_goal: int
    posterior_true: float
    posterior_best: float
    n_goals: int

    @property
    def correct(self) -> bool:
        return self.true_goal == self.best_goal


def judge(event: Event, pred: Predictions, rows: np.ndarray) -> Judgement | None:
    """Score one event given the predictions made at `pred.stamp` (the moment, or before it) and the
    vehicle's real future rows after that stamp."""
    tab = pred.table[pred.table['id'] == event.vehicle]
    if tab.size == 0:
        return None
    veh = rows[(rows['vehicle'] == event.vehicle)]
    goals = np.unique(tab['goal'])
    err = np.zeros(goals.size)
    for tt in TRUTH_TIMES:
        fut = veh[np.abs(veh['t'] - (pred.stamp + tt)) < 0.05]
        if fut.size == 0:
            return None
        at_t = tab[np.abs(tab['t'] - tt) < 1e-3]
        y_goal = np.array([at_t['y'][at_t['goal'] == g][0] for g in goals])
        err += np.abs(y_goal - fut['y'][0])
    prob = np.array([tab['probability'][tab['goal'] == g][0] for g in goals], dtype=np.float64)
    true_goal = int(goals[np.argmin(err)])
    best = int(goals[np.argmax(prob)])
    return Judgement(event, true_goal, best, float(prob[goals == true_goal][0]), float(prob.max()), goals.size)


def evaluate(predictor, rows: np.ndarray, site: str, frames, offset: float = 0.0) -> list[Judgement]:
    """Run `predictor` over `frames` (in time order) and judge every event `offset` seconds after its
    moment (negative: before it, to see how early the goal is recognised)."""
    events = manoeuvre_events(rows, site)
    by_t: dict[float, list[Event]] = {}
    for ev in events:
        by_t.setdefault(round(ev.t + offset, 3), []).append(ev)
    out: list[Judgement] = []
    for fr in frames:
        pred = predictor.step(fr)
        for ev in by_t.get(round(fr.stamp, 3), ()):
            j = judge(ev, pred, rows)
            if j is not None:
                out.append(j)
    return out


def summary(judgements: list[Judgement]) -> dict[str, tuple[int, int]]:
    """kind -> (correct, total), plus 'all'."""
    out: dict[str, tuple[int, int]] = {}
    for kind in ('exit', 'merge', 'change', 'all'):
        sel = [j for j in judgements if kind == 'all' or j.event.kind == kind]
        out[kind] = (sum(j.correct for j in sel), len(sel))
    return out
