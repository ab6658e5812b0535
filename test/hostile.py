"""Hostile-input scenes shared by the core and the DDS tests: real I-80 traffic with one fault per frame.

`scene(shared_ngsim)` gives the clean frames (real NGSIM I-80, the first N_AGENTS vehicles of the bundled
scene) and `faulty(frames, formats)` the same sequence with one fault in every third frame; each
fault's `absent` frame is the frame with the faulty row simply left out (for an added row: the clean
frame), against which every prediction must match. Faults of an existing vehicle replace its row.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flash_ros.data import ngsim
from flash_ros.frame import Frame

I80_SCENE = 'i80/i80_0400-0415_scene_200veh_10s.csv.gz'
N_AGENTS = 60
#: clean frames before the first fault (the histories fill), and clean frames after each fault
LEAD_IN, GAP = 4, 2
#: Index (in id order) of the vehicle a fault hits.
VICTIM = 7


@dataclass
class Fault:
    name: str
    apply: Callable[[np.ndarray], np.ndarray]  # clean rows -> rows with the fault
    reason: str  # the counter that must count it: a gate reason, or 'decoder' (dropped by the input decoder)
    formats: tuple[str, ...] = ('reader', 'table', 'flash', 'autoware')  # input paths it reaches the core by


def _set(**values) -> Callable[[np.ndarray], np.ndarray]:
    def apply(rows: np.ndarray) -> np.ndarray:
        out = rows.copy()
        for name, v in values.items():
            out[name][VICTIM] = v
        return out
    return apply


def _append(make: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    return lambda rows: np.concatenate([rows, make(rows)])


def _zero_row(rows: np.ndarray) -> np.ndarray:
    return np.zeros(1, rows.dtype)  # id 0, class unknown, 0 x 0 m at the origin


def _duplicate(rows: np.ndarray) -> np.ndarray:
    dup = rows[VICTIM:VICTIM + 1].copy()
    dup['x'] += 30.0  # a second row for the same id, elsewhere: the first is kept
    return dup


# Autoware's decoder replaces unusable sizes by 4.6 x 1.8 m and maps labels to classes (docs/node.md,
# "Autoware"), so the size and class faults reach the core only through the other paths; NaN / inf and
# duplicates are dropped by the decoders before the core (reader: by the gates).
_NOT_AUTOWARE = ('reader', 'table', 'flash')
FAULTS = [
    Fault('x = 1e308', _set(x=1e308), 'off_extent'),
    Fault('y = -1e6', _set(y=-1e6), 'off_extent'),
    Fault('negative size', _set(length=-4.5, width=-1.8), 'size', _NOT_AUTOWARE),
    Fault('all-zero object', _append(_zero_row), 'size', _NOT_AUTOWARE),
    Fault('length 60 m', _set(length=60.0), 'size', _NOT_AUTOWARE),
    Fault('width 9 m', _set(width=9.0), 'size', _NOT_AUTOWARE),
    Fault('speed 150 m/s', _set(vx=150.0), 'speed'),
    Fault('class 9', _set(**{'class': 9}), 'class', _NOT_AUTOWARE),
    Fault('NaN x', _set(x=np.nan), 'nonfinite'),
    Fault('inf vy', _set(vy=np.inf), 'nonfinite'),
    Fault('duplicate id elsewhere', _append(_duplicate), 'duplicate'),
]


def scene(shared_ngsim) -> list[Frame]:
    """Clean real frames: the first N_AGENTS vehicles (by id) of the I-80 scene, every one in every frame."""
    tracks = ngsim.read_ngsim(shared_ngsim / I80_SCENE, site='i80')
    frames = list(ngsim.frames(tracks.rows))
    ids = np.sort(frames[0].objects['id'])[:N_AGENTS]
    out = []
    for f in frames[:LEAD_IN + (GAP + 1) * len(FAULTS) + GAP]:
        objs = np.sort(f.objects[np.isin(f.objects['id'], ids)], order='id')
        assert objs.size == N_AGENTS
        out.append(Frame(f.stamp, objs, f.frame_id))
    return out


def faulty(frames: list[Frame], fmt: str) -> tuple[list[Frame], list[Frame], dict[int, Fault]]:
    """(frames with one fault per third frame, the same frames with the faulty row absent, frame index -> fault)."""
    hit, absent, where = [], [], {}
    faults = [f for f in FAULTS if fmt in f.formats]
    for k, f in enumerate(frames):
        j = k - LEAD_IN
        if j >= 0 and j % (GAP + 1) == 0 and j // (GAP + 1) < len(faults):
            fault = faults[j // (GAP + 1)]
            where[k] = fault
            bad = fault.apply(f.objects)
            hit.append(Frame(f.stamp, bad, f.frame_id))
            changed = bad.size == f.objects.size
            keep = np.ones(f.objects.size, bool)
            if changed:
                keep[VICTIM] = False
            absent.append(Frame(f.stamp, f.objects[keep], f.frame_id))
        else:
            hit.append(f)
            absent.append(f)
    return hit, absent, where


def assert_same_predictions(got: np.ndarray, want: np.ndarray, what: str) -> None:
    """Equal prediction tables: same rows (id, goal, t), positions within 1e-9 m, the rest equal."""
    assert got.size == want.size, f'{what}: {got.size} rows, expected {want.size}'
    for name in ('id', 'goal', 'goal_type', 't'):
        assert np.array_equal(got[name], want[name]), f'{what}: {name} differs'
    for name in ('x', 'y'):
        err = np.abs(got[name] - want[name]).max(initial=0.0)
        assert err <= 1e-9, f'{what}: {name} differs by {err} m'
    for name in ('probability', 'yaw', 'speed', 'cov_xx', 'cov_xy', 'cov_yy'):
        assert np.allclose(got[name], want[name], rtol=1e-6, atol=1e-7), f'{what}: {name} differs'


def all_finite(table: np.ndarray) -> bool:
    return all(bool(np.isfinite(table[n]).all()) for n in table.dtype.names if table.dtype[n].kind == 'f')
