"""Offline evaluation of predictions against NGSIM ground truth, on the benchmark protocol.

Why a library (the `evaluate` CLI is a thin shell): the demo, the benchmarks and the
tests all need the same numbers from the same code path. Ground truth is the object
table the predictor sees (a bag's /objects decoded through the codec, or the frames
`ngsim.frames` builds from an NGSIM file), so a recorded live run and an offline
`Predictor` run over the same bag are scored identically.

Pipeline
1. `Scene`: the frames (what a predictor sees) and the truth rows (period, vehicle,
   frame, x, y, lane) built from them, the split of every row and its behaviour label.
2. Windows: `protocol.windows` (31-state history, >= 1 future frame, split, stride),
   their 25 true future points and their validity (`protocol.future_xy`).
3. Predictions for each window, per method, from one of
   - a recorded prediction stream (`--predictions`), scored where its stamps meet a window;
   - `Predictor` runs (`--run`), in two modes:
     * `stream`: one predictor over all frames, state carried on, as deployed;
     * `protocol`: every prediction time T starts from an empty posterior: the predictor
       is reset and stepped over frames T-30 .. T of the scene, and the predictions at T
       are scored for every agent with a window at T. With `stride` S all agents share the
       prediction times (frame % S == 0), so one reset-and-run serves every window of a
       time; the cost is 31 / S predictor steps per frame (3.1 for S = 10).
   `isolate` runs each vehicle alone (frames holding only it), e.g. for the US-101 subset
   whose neighbours are missing.
4. Per-window errors (`protocol.horizon_errors` of the most likely goal,
   `protocol.multimodal_errors` over all goals), kept per window so that any stratum
   (follow / change lane, site, period) is aggregated exactly; every method is scored on
   the windows that every method predicted (`common`).

Determinism: predictors are deterministic and runs are merged in a fixed order,
whatever the number of worker processes.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from flash_ros.config import PredictorConfig
from flash_ros.data import protocol as P
from flash_ros.data.leaders import is_leader
from flash_ros.evaluation import calibration, feasibility
from flash_ros.evaluation.feasibility import ACCEL_LIMIT, JERK_LIMIT
from flash_ros.frame import OBJECT_DTYPE, Frame, GoalType, Predictions

#: (acceleration [m/s^2], jerk [m/s^3]) limits of the feasibility check
Limits = tuple[float, float]
LIMITS: Limits = (ACCEL_LIMIT, JERK_LIMIT)

#: Truth rows built from frames: what the scorer needs of a track.
TRUTH_DTYPE = np.dtype([
    ('period', '<i4'), ('vehicle', '<i4'), ('frame', '<i4'), ('t', '<f8'),
    ('x', '<f8'), ('y', '<f8'), ('yaw', '<f8'), ('length', '<f4'), ('lane', '<i2'),
])

#: Every method `Predictor` offers; the report lists them in this order.
METHODS = ('flash', 'cv', 'da')
#: Said beside every figure from a scene with ego vehicles (the real US-101 ego scenes, SOURCES.md 2b).
EGO_SCENE_NOTE = ('ego scene: positions and speeds smoothed at the source (centred Savitzky-Golay, about +-1 s), '
                  'only the ego\'s neighbourhood is complete')
#: Which vehicles' windows are scored: every vehicle, or the ego vehicles of an ego scene.
TARGETS = ('all', 'ego')
#: Scored time step [s] (5 Hz) and the tolerance when matching predicted times to it.
SCORE_DT = 0.2
T_TOL = 0.02
#: Frame period of NGSIM [s].
FRAME_DT = 0.1


class EvaluationError(RuntimeError):
    """The inputs cannot be evaluated; the message says which input and why."""


# --------------------------------------------------------------------------- scenes

@dataclass
class Scene:
    """One recording: the frames a predictor sees and the truth rows scored against.

    `frame_no[i]` is the 10 Hz frame number of `frames[i]` (consecutive numbers are
    0.1 s apart); `rows` are TRUTH_DTYPE sorted by (period, vehicle, frame) with
    `frame` on the same numbering. `split` is the protocol split code of every row
    (-1 unknown), `change` its change-lane label.
    """

    name: str
    site: str
    data: str
    frames: list[Frame]
    frame_no: np.ndarray
    rows: np.ndarray
    split: np.ndarray
    change: np.ndarray
    notes: list[str] = field(default_factory=list)
    #: Vehicles an `Ego` column flags (the real US-101 ego scenes): what `targets='ego'` scores.
    egos: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def stamps(self) -> np.ndarray:
        return np.array([f.stamp for f in self.frames], dtype=np.float64)


def frame_numbers(stamps: np.ndarray, where: str) -> np.ndarray:
    """10 Hz frame numbers of increasing stamps; stamps off the 0.1 s grid raise."""
    stamps = np.asarray(stamps, dtype=np.float64)
    if stamps.size == 0:
        raise EvaluationError(f'{where}: no frames')
    rel = (stamps - stamps[0]) / FRAME_DT
    no = np.rint(rel).astype(np.int64)
    off = np.abs(rel - no) > 0.05
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        raise EvaluationError(f'{where}: frame {i} at stamp {stamps[i]:.3f} s is not on the 10 Hz grid of the first '
                              f'frame ({stamps[0]:.3f} s)')
    if np.any(np.diff(no) <= 0):
        i = int(np.flatnonzero(np.diff(no) <= 0)[0]) + 1
        raise EvaluationError(f'{where}: frame {i} at stamp {stamps[i]:.3f} s does not come after the previous one')
    return no


def truth_rows(frames: Sequence[Frame], frame_no: np.ndarray) -> np.ndarray:
    """TRUTH_DTYPE rows (period 0) of every object of every frame, sorted by (vehicle, frame)."""
    sizes = np.array([f.objects.size for f in frames], dtype=np.int64)
    objs = np.concatenate([f.objects for f in frames]) if frames else np.zeros(0)
    rows = np.zeros(int(sizes.sum()), TRUTH_DTYPE)
    rows['vehicle'] = objs['id']
    rows['frame'] = np.repeat(frame_no, sizes)
    rows['t'] = np.repeat([f.stamp for f in frames], sizes)
    for k in ('x', 'y', 'yaw', 'length'):
        rows[k] = objs[k]
    rows = rows[np.lexsort((rows['frame'], rows['vehicle']))]
    dup = (rows['vehicle'][1:] == rows['vehicle'][:-1]) & (rows['frame'][1:] == rows['frame'][:-1])
    if np.any(dup):
        i = int(np.flatnonzero(dup)[0])
        raise EvaluationError(f'object id {rows["vehicle"][i]} appears twice in frame {rows["frame"][i]}')
    return rows


def map_lanes(rows: np.ndarray, site: str, roadmap=None) -> np.ndarray:
    """NGSIM lane numbers of truth rows from the site map (for inputs without Lane_ID).

    Taken at the front centre, as NGSIM assigns Lane_ID and as `read_ngsim` derives it.
    """
    from flash_ros.data.ngsim import lanes_from_map
    if roadmap is None:
        from flash_ros.map.roadmap import RoadMap
        roadmap = RoadMap.for_site(site)
    half = 0.5 * rows['length'].astype(np.float64)
    return lanes_from_map(roadmap, rows['x'] + half * np.cos(rows['yaw']), rows['y'] + half * np.sin(rows['yaw']),
                          rows['yaw'])


def scene_from_frames(frames: Sequence[Frame], *, name: str, site: str, data: str,
                      split_of_vehicle: dict[int, str] | None = None, lanes: np.ndarray | None = None,
                      roadmap=None) -> Scene:
    """Scene from decoded frames (a bag): truth = the frames' own objects.

    `split_of_vehicle` maps object id -> split name (the bag's metadata); without it the
    split is computed from the largest id in the frames (right only for whole files).
    `lanes` (per truth row) overrides the lane numbers, else they come from the site map.
    """
    frames = list(frames)
    no = frame_numbers(np.array([f.stamp for f in frames]), name)
    rows = truth_rows(frames, no)
    real = ~is_leader(rows['vehicle'])  # a reconstructed leader is context, never scored
    if not real.all():
        rows = rows[real]
        lanes = None if lanes is None else lanes[real]
    if lanes is not None:
        rows['lane'] = lanes
    else:
        rows['lane'] = map_lanes(rows, site, roadmap)
    if split_of_vehicle is not None:
        ids = np.unique(rows['vehicle'])
        names = np.array([str(split_of_vehicle.get(int(v), split_of_vehicle.get(str(int(v)), ''))) for v in ids])
        code_of = np.full(ids.size, -1, np.int8)
        for i, s in enumerate(P.SPLITS):
            code_of[names == s] = i
        split = code_of[np.searchsorted(ids, rows['vehicle'])]
    else:
        split = P.row_split_code(rows)
    return Scene(name=name, site=site, data=data, frames=frames, frame_no=no, rows=rows, split=split,
                 change=P.behaviour_labels(rows, site))


def scene_from_bag(path, *, data: str | None = None, roadmap=None) -> Scene:
    """Scene of a bag: /objects through the codec, site and split from its metadata."""
    from flash_ros.ros.bag import read_frames, read_metadata
    meta = read_metadata(path) or {}
    site = meta.get('site')
    if site not in ('us101', 'i80'):
        raise EvaluationError(f'{path}: bag metadata has no site us101 / i80 (got {site!r})')
    split_map = metadata_split(meta)
    frames = list(read_frames(path))
    sources = ' '.join(str(x.get('path', '')) for x in meta.get('sources', []) if isinstance(x, dict))
    label = data or data_label(f'{path} {sources}', meta)
    scene = scene_from_frames(frames, name=os.path.basename(str(path).rstrip('/')), site=site, data=label,
                              split_of_vehicle=split_map, roadmap=roadmap)
    if split_map is None:
        scene.notes.append('split from the largest object id of the bag (no split in its metadata)')
    if meta.get('leaders'):
        scene.notes.append(f"leaders {meta['leaders']}")
    scene.egos = np.asarray(meta.get('egos') or [], np.int64)
    if scene.egos.size:
        scene.notes.append(EGO_SCENE_NOTE)
    scene.notes.append('behaviour labels from map lanes at the front centre (a bag carries no Lane_ID)')
    return scene


def metadata_split(meta: dict) -> dict[int, str] | None:
    """vehicle id -> split name from a bag's metadata (`recordings[*].split` = {name: [ids]} of ngsim_to_bag)."""
    out: dict[int, str] = {}
    for rec in meta.get('recordings', []) or []:
        for name, ids in (rec.get('split') or {}).items():
            for v in ids:
                out[int(v)] = name
    split = meta.get('split')
    if isinstance(split, dict):  # flat {id: name}
        out.update({int(k): v for k, v in split.items()})
    return out or None


def only_vehicles(scene: Scene, ids: np.ndarray) -> Scene:
    """The scene with only these vehicles in its frames (truth rows and frame numbering unchanged)."""
    ids = np.asarray(ids)
    frames = [Frame(f.stamp, f.objects[np.isin(f.objects['id'], ids)], f.frame_id) for f in scene.frames]
    return dataclasses.replace(scene, frames=frames)


def scenes_from_ngsim(path, *, site: str | None = None, data: str | None = None, roadmap=None,
                      leaders: bool = False) -> list[Scene]:
    """One Scene per period of an NGSIM file (read_ngsim); Lane_ID from the file or the map.

    `leaders` adds each vehicle's leader reconstructed from Space_Headway (`data.leaders`) to the
    frames (context only: leaders are never scored).
    """
    from flash_ros.data.ngsim import frames as ngsim_frames
    from flash_ros.data.ngsim import read_ngsim
    site = site or guess_site(str(path))
    if site is None:
        raise EvaluationError(f'{path}: cannot tell the site from the file name; pass --site us101 or i80')
    tracks = read_ngsim(path, site=site, roadmap=roadmap)
    if leaders:
        from flash_ros.data.leaders import with_leaders
        from flash_ros.map.roadmap import RoadMap
        tracks = with_leaders(tracks, path, roadmap or RoadMap.for_site(site))
    label = data or data_label(str(path), {})
    out = []
    periods = np.unique(tracks.rows['period'])
    for p in periods:
        rows = tracks.rows[tracks.rows['period'] == p]
        frames = list(ngsim_frames(rows))
        no = rows['frame'].min() + frame_numbers(np.array([f.stamp for f in frames]), str(path))
        rows = rows[~is_leader(rows['vehicle'])]
        truth = np.zeros(rows.size, TRUTH_DTYPE)
        for k in ('period', 'vehicle', 'frame', 't', 'x', 'y', 'yaw', 'length', 'lane'):
            truth[k] = rows[k]
        # the same numbers the predictor sees (a bag carries OBJECT_DTYPE's types too)
        for k in ('x', 'y', 'yaw'):
            truth[k] = truth[k].astype(OBJECT_DTYPE[k])
        name = os.path.basename(str(path))
        pname = tracks.periods[p] if p < len(tracks.periods) and tracks.periods[p] else ''
        scene = Scene(name=f'{name}:{pname}' if pname and len(periods) > 1 else name, site=site, data=label,
                      frames=frames, frame_no=no, rows=truth, split=P.row_split_code(truth),
                      change=P.behaviour_labels(truth, site))
        if tracks.lane_source != 'file':
            scene.notes.append(f'Lane_ID from {tracks.lane_source} (not in the file)')
        if tracks.leaders:
            scene.notes.append(f'leaders {tracks.leaders}')
        scene.egos = np.asarray(tracks.egos, np.int64)
        if scene.egos.size:
            scene.notes.append(EGO_SCENE_NOTE)
        out.append(scene)
    return out


def guess_site(path: str) -> str | None:
    p = path.lower().replace('-', '').replace('_', '')
    if 'us101' in p or any(s in p for s in ('0750am', '0805am', '0820am')):
        return 'us101'
    if 'i80' in p or any(s in p for s in ('0400', '0500', '0515')):
        return 'i80'
    return None


def data_label(path: str, meta: dict) -> str:
    """What the data is, for every report: 'simulated replica', 'real NGSIM' or as the metadata says."""
    src = str(meta.get('data') or meta.get('source') or '').lower()
    p = path.lower()
    if 'replica' in src or 'simulat' in src or 'replica' in p or 'sample-' in p:
        return 'simulated replica'
    if 'real' in src or 'subset' in p or 'scene' in p or 'ngsim' in src:
        return 'real NGSIM'
    return src or 'unknown'


def is_ngsim_file(path: str) -> bool:
    p = str(path).lower()
    return p.endswith(('.txt', '.txt.gz', '.csv', '.csv.gz'))


# --------------------------------------------------------------------------- windows

@dataclass
class Windows:
    """The scored samples of one scene, sorted by (frame position, vehicle)."""

    row: np.ndarray  # index into scene.rows
    pos: np.ndarray  # index into scene.frames of the prediction time
    vehicle: np.ndarray
    true: np.ndarray  # (n, 25, 2)
    valid: np.ndarray  # (n, 25)
    change: np.ndarray  # (n,)
    heading: np.ndarray  # (n,) yaw at the prediction time [rad]
    start: np.ndarray  # (n, 2) true position at the prediction time [m]

    def __len__(self) -> int:
        return self.row.size

    def at(self, pos: int) -> slice:
        lo, hi = np.searchsorted(self.pos, [pos, pos + 1])
        return slice(int(lo), int(hi))

    def take(self, keep: np.ndarray) -> Windows:
        """The windows where `keep` (n,) bool is True, in the same order."""
        keep = np.asarray(keep)
        if keep.dtype != bool or keep.shape != (len(self),):
            raise EvaluationError(f'Windows.take: keep must be a bool array of shape ({len(self)},), got '
                                  f'{keep.dtype} {keep.shape}')
        return Windows(**{f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self)})


def scene_windows(scene: Scene, split: str | None, stride: int, full_horizon: bool = False,
                  targets: str = 'all') -> Windows:
    """Protocol windows of a scene (split None or 'all' = every vehicle); `full_horizon` keeps those reaching 5 s;
    `targets='ego'` keeps the windows of the scene's ego vehicles only (every vehicle is still predicted)."""
    split = None if split in (None, 'all') else split
    if targets not in TARGETS:
        raise EvaluationError(f'targets must be one of {", ".join(TARGETS)}, got {targets!r}')
    if targets == 'ego' and scene.egos.size == 0:
        raise EvaluationError(f'{scene.name}: --targets ego needs ego vehicles (an Ego column, or egos in the '
                              'bag metadata); this input has none')
    code = scene.split
    if split is not None and np.all(code < 0):
        raise EvaluationError(f'{scene.name}: no split known for any vehicle; use --split all')
    idx = P.windows(scene.rows, split, stride, labels=np.where(code < 0, 99, code) if split else None)
    pos = np.searchsorted(scene.frame_no, scene.rows['frame'][idx])
    order = np.lexsort((scene.rows['vehicle'][idx], pos))
    idx, pos = idx[order], pos[order]
    true, valid = P.future_xy(scene.rows, idx)
    keep = np.ones(idx.size, bool)
    if full_horizon:
        keep &= valid[:, -1]
    if targets == 'ego':
        keep &= np.isin(scene.rows['vehicle'][idx], scene.egos)
    if not keep.all():
        idx, pos, true, valid = idx[keep], pos[keep], true[keep], valid[keep]
    start = np.stack([scene.rows['x'][idx], scene.rows['y'][idx]], axis=1).astype(np.float64)
    return Windows(row=idx, pos=pos, vehicle=scene.rows['vehicle'][idx].astype(np.int64), true=true, valid=valid,
                   change=scene.change[idx], heading=scene.rows['yaw'][idx].astype(np.float64), start=start)


# --------------------------------------------------------------------------- scoring

@dataclass
class Scores:
    """Per-window errors of one method; rows follow the Windows order. NaN = not reached / not predicted.

    `lon` / `lat` split the most likely trajectory's error at 1..5 s into the components along
    and across the vehicle's heading at the prediction time (signed, predicted minus true):
    the along-track part is the motion profile's, the across-track part the goal's and path's.
    """

    ml: np.ndarray  # (n, 5) error of the most likely trajectory
    min_ade: np.ndarray
    min_fde: np.ndarray
    nll: np.ndarray
    found: np.ndarray  # (n,) bool: the method predicted this window
    goals: np.ndarray  # (n,) number of goals predicted
    lon: np.ndarray  # (n, 5) signed along-heading error of the most likely trajectory
    lat: np.ndarray  # (n, 5) signed across-heading error
    d2: np.ndarray  # (n, 5) squared Mahalanobis distance of the truth under the most likely goal's covariance
    mix95: np.ndarray  # (n, 5) 1 / 0: the truth is inside the mixture's 95 % region (NaN: not reached)
    ml_change: np.ndarray  # (n,) bool: the most likely goal is a lane change
    viol: np.ndarray  # (n, 4) violating steps of the most likely trajectory (feasibility.KINDS)
    vsteps: np.ndarray  # (n, 2) acceleration and jerk samples judged

    FIELDS = ('ml', 'min_ade', 'min_fde', 'nll', 'found', 'goals', 'lon', 'lat', 'd2', 'mix95', 'ml_change', 'viol',
              'vsteps')

    @staticmethod
    def empty(n: int) -> Scores:
        nan = np.full((n, 5), np.nan)
        return Scores(nan, nan.copy(), nan.copy(), nan.copy(), np.zeros(n, bool), np.zeros(n, np.int64), nan.copy(),
                      nan.copy(), nan.copy(), nan.copy(), np.zeros(n, bool), np.zeros((n, 4), np.int64),
                      np.zeros((n, 2), np.int64))

    def put(self, where: np.ndarray, other: Scores) -> None:
        for k in self.FIELDS:
            getattr(self, k)[where] = getattr(other, k)

    def take(self, index) -> Scores:
        return Scores(*(getattr(self, k)[index] for k in self.FIELDS))

    @staticmethod
    def concat(parts: Iterable[Scores]) -> Scores:
        parts = list(parts)
        return Scores(*(np.concatenate([getattr(p, k) for p in parts]) for k in Scores.FIELDS))


def mixture_arrays(table: np.ndarray, vehicles: np.ndarray, *, with_ids: bool = False):
    """Pad a prediction table to per-window arrays at the 25 scored times.

    `vehicles` (n,) sorted ascending: the windows of one prediction time. Returns
    `pred (n, G, 25, 2)`, `prob (n, G)`, `cov (n, G, 25, 2, 2)`, `goal_valid (n, G)`,
    `goal_type (n, G)`; goals in ascending goal id. Scored points a goal lacks are NaN.
    `with_ids` appends `goal_id (n, G)` (int64, -1 for padding).
    """
    n = vehicles.size
    step = np.rint(table['t'].astype(np.float64) / SCORE_DT).astype(np.int64)
    keep = (np.abs(table['t'] - step * SCORE_DT) < T_TOL) & (step >= 1) & (step <= 25)
    tab = table[keep]
    step = step[keep] - 1
    w = np.searchsorted(vehicles, tab['id'].astype(np.int64))
    w_c = np.minimum(w, max(n - 1, 0))
    hit = (w < n) & (vehicles[w_c] == tab['id']) if n else np.zeros(tab.size, bool)
    tab, w, step = tab[hit], w_c[hit], step[hit]
    key = (w.astype(np.int64) << 32) | tab['goal'].astype(np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    uw = uniq >> 32
    rank = np.arange(uniq.size) - np.searchsorted(uw, uw)
    g = int(rank.max()) + 1 if uniq.size else 0
    pred = np.full((n, g, 25, 2), np.nan)
    cov = np.full((n, g, 25, 2, 2), np.nan)
    prob = np.zeros((n, g))
    goal_valid = np.zeros((n, g), bool)
    goal_type = np.zeros((n, g), np.int64)
    r = rank[inv]
    pred[w, r, step, 0] = tab['x']
    pred[w, r, step, 1] = tab['y']
    cov[w, r, step, 0, 0] = tab['cov_xx']
    cov[w, r, step, 0, 1] = tab['cov_xy']
    cov[w, r, step, 1, 0] = tab['cov_xy']
    cov[w, r, step, 1, 1] = tab['cov_yy']
    prob[w, r] = tab['probability']
    goal_valid[w, r] = True
    goal_type[w, r] = tab['goal_type']
    if with_ids:
        goal_id = np.full((n, g), -1, np.int64)
        goal_id[w, r] = tab['goal']
        return pred, prob, cov, goal_valid, goal_type, goal_id
    return pred, prob, cov, goal_valid, goal_type


def score_table(table: np.ndarray, vehicles: np.ndarray, true: np.ndarray, valid: np.ndarray,
                where: str = '', heading: np.ndarray | None = None, start: np.ndarray | None = None,
                limits: Limits = LIMITS) -> Scores:
    """Score one prediction table against the windows (vehicles, true, valid) of its time.

    `heading` (n,) [rad]: the vehicles' yaw at the prediction time, for the along / across split
    of the error (NaN without it). `start` (n, 2): the true positions at the prediction time, the
    first point of the feasibility check (`limits` = acceleration and jerk limits; zero counts
    without it).
    """
    pred, prob, cov, goal_valid, goal_type = mixture_arrays(table, vehicles)
    n = vehicles.size
    try:
        mm = P.multimodal_errors(pred, prob, cov, goal_valid, true, valid)
    except P.ProtocolError as exc:
        raise EvaluationError(f'{where}: {exc} (does every goal cover 0.2 ... 5.0 s?)') from None
    ml_goal = mm['ml_goal']
    found = ml_goal >= 0
    ml_pred = np.zeros((n, 25, 2))
    ml_pred[found] = pred[np.flatnonzero(found), ml_goal[found]]
    ml_valid = valid & found[:, None]
    ml = P.horizon_errors(np.where(ml_valid[..., None], ml_pred, 0.0), true, ml_valid)
    h = P.HORIZON_INDEX
    d = ml_pred[:, h] - true[:, h]
    ok = np.isfinite(ml)
    if heading is None:
        lon = lat = np.full((n, 5), np.nan)
    else:
        c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
        lon = np.where(ok, d[..., 0] * c + d[..., 1] * s, np.nan)
        lat = np.where(ok, -d[..., 0] * s + d[..., 1] * c, np.nan)
    rows = np.flatnonzero(found)
    ml_cov = np.tile(np.eye(2), (n, 5, 1, 1))
    ml_cov[rows] = cov[rows, ml_goal[found]][:, h]
    d2 = np.where(ok, calibration.mahalanobis2(np.where(ok[..., None], d, 0.0), ml_cov), np.nan)
    mix = calibration.mixture_inside95(pred[:, :, h], cov[:, :, h], prob, goal_valid,
                                       np.where(np.isfinite(true[:, h]), true[:, h], np.nan))
    mix = np.where(ok, mix, np.nan)
    ml_change = np.zeros(n, bool)
    ml_change[rows] = np.isin(goal_type[rows, ml_goal[found]], (GoalType.CHANGE_LEFT, GoalType.CHANGE_RIGHT))
    if start is None:
        viol, vsteps = np.zeros((n, 4), np.int64), np.zeros((n, 2), np.int64)
    else:
        pts_ok = np.isfinite(ml_pred).all(axis=2) & found[:, None]
        viol, vsteps = feasibility.violations(start, ml_pred, pts_ok, heading if heading is not None else np.zeros(n),
                                              SCORE_DT, accel_limit=limits[0], jerk_limit=limits[1])
    return Scores(ml=ml, min_ade=mm['min_ade'], min_fde=mm['min_fde'], nll=mm['nll'], found=found,
                  goals=goal_valid.sum(axis=1), lon=lon, lat=lat, d2=d2, mix95=mix, ml_change=ml_change, viol=viol,
                  vsteps=vsteps)


# --------------------------------------------------------------------------- running predictors

@dataclass
class Run:
    """One predictor run: reset, step frames [start, stop), score windows at `score_at` positions."""

    start: int
    stop: int
    score_at: np.ndarray
    vehicle: int | None = None
    stream: bool = False  # after a failed step: reset and go on (as the node) instead of dropping the run

    @property
    def steps(self) -> int:
        return self.stop - self.start


def plan_runs(scene: Scene, wins: Windows, mode: str, isolate: bool) -> list[Run]:
    """The predictor runs that produce every window's prediction in `mode`."""
    if len(wins) == 0:
        return []
    nf = len(scene.frames)
    if mode == 'stream':
        if not isolate:
            return [Run(0, nf, np.unique(wins.pos), stream=True)]
        runs = []
        for v in np.unique(wins.vehicle):
            sel = scene.rows['vehicle'] == v
            pos = np.searchsorted(scene.frame_no, scene.rows['frame'][sel])
            runs.append(Run(int(pos.min()), int(pos.max()) + 1, np.unique(wins.pos[wins.vehicle == v]), int(v),
                            stream=True))
        return runs
    if mode != 'protocol':
        raise EvaluationError(f"mode must be 'protocol' or 'stream', got {mode!r}")
    runs = []
    if not isolate:
        for p in np.unique(wins.pos):
            start = int(np.searchsorted(scene.frame_no, scene.frame_no[p] - P.HISTORY))
            runs.append(Run(start, int(p) + 1, np.array([p])))
        return runs
    for p, v in zip(wins.pos, wins.vehicle, strict=True):
        start = int(np.searchsorted(scene.frame_no, scene.frame_no[p] - P.HISTORY))
        runs.append(Run(start, int(p) + 1, np.array([p]), int(v)))
    return runs


@dataclass
class Timing:
    """Runtime of one method: predictor steps, wall time, and the sum of `timings_ms` per component."""

    steps: int = 0
    agents: int = 0
    wall_s: float = 0.0
    components_ms: dict[str, float] = field(default_factory=dict)
    errors: int = 0
    first_error: str = ''

    def add(self, other: Timing) -> None:
        self.errors += other.errors
        self.first_error = self.first_error or other.first_error
        self.steps += other.steps
        self.agents += other.agents
        self.wall_s += other.wall_s
        for k, v in other.components_ms.items():
            self.components_ms[k] = self.components_ms.get(k, 0.0) + v

    def per_step(self) -> dict[str, float]:
        return {k: v / max(self.steps, 1) for k, v in self.components_ms.items()}


PredictorFactory = Callable[[str], object]
#: Called by `execute_runs` with (window indices, Predictions) at every scored time: the analyses that need
#: more of a prediction than `score_table` keeps (e.g. one goal's trajectory) read it here.
RunTap = Callable[[np.ndarray, Predictions], None]
#: `evaluate_scenes`' tap: (scene index, scene, its windows, method, window indices, Predictions).
SceneTap = Callable[[int, Scene, Windows, str, np.ndarray, Predictions], None]


def default_factory(cfg: PredictorConfig, roadmap=None, model=None) -> PredictorFactory:
    """method -> Predictor(cfg with that method), sharing one map and one model."""
    from flash_ros.predictor import Predictor

    def make(method: str):
        c = copy.deepcopy(cfg)
        c.method = method
        return Predictor(c, roadmap=roadmap, model=model)
    return make


def execute_runs(scene: Scene, wins: Windows, runs: Sequence[Run], predictor, where: str,
                 keep_tables: set[int] | None = None, progress=None,
                 limits: Limits = LIMITS, *,
                 tap: RunTap | None = None) -> tuple[Scores, Timing, dict[int, Predictions]]:
    """Execute runs with one predictor; returns scores for every window (NaN where no run scored it).

    `tap(sel, predictions)` is called wherever windows `sel` are scored, with the step's Predictions."""
    scores = Scores.empty(len(wins))
    timing = Timing()
    kept: dict[int, Predictions] = {}
    for run in runs:
        predictor.reset()
        score_set = set(int(p) for p in run.score_at)
        t0 = time.perf_counter()
        for pos in range(run.start, run.stop):
            frame = scene.frames[pos]
            if run.vehicle is not None:
                frame = Frame(stamp=frame.stamp, objects=frame.objects[frame.objects['id'] == run.vehicle],
                              frame_id=frame.frame_id)
            try:
                out = predictor.step(frame)
            except Exception as exc:  # a predictor bug must not hide the other windows: count it, reset, go on
                timing.errors += 1
                timing.first_error = timing.first_error or f'{where} frame {scene.frame_no[pos]}: ' \
                    f'{type(exc).__name__}: {exc}'
                predictor.reset()
                if run.stream:
                    continue
                break
            timing.steps += 1
            timing.agents += frame.objects.size
            for k, v in (out.timings_ms or {}).items():
                timing.components_ms[k] = timing.components_ms.get(k, 0.0) + float(v)
            if pos in score_set:
                sl = wins.at(pos)
                sel = np.arange(sl.start, sl.stop)
                if run.vehicle is not None:
                    sel = sel[wins.vehicle[sel] == run.vehicle]
                scores.put(sel, score_table(out.table, wins.vehicle[sel], wins.true[sel], wins.valid[sel],
                                            f'{where} frame {scene.frame_no[pos]}', wins.heading[sel],
                                            wins.start[sel], limits))
                if tap is not None:
                    tap(sel, out)
                if keep_tables is not None and pos in keep_tables and run.vehicle is None:
                    kept[pos] = out
        timing.wall_s += time.perf_counter() - t0
        if progress is not None:
            progress.update(run.steps)
    return scores, timing, kept


def score_recorded(scene: Scene, wins: Windows, predictions: Iterable[Predictions], where: str,
                   keep_tables: set[int] | None = None,
                   limits: Limits = LIMITS) -> tuple[Scores, Timing, dict[int, Predictions]]:
    """Score a recorded prediction stream: each message counts at the frame of its stamp."""
    stamps = scene.stamps
    scores = Scores.empty(len(wins))
    timing = Timing()
    kept = {}
    seen = 0
    for pred in predictions:
        seen += 1
        pos = int(np.searchsorted(stamps, pred.stamp - 1e-3))
        if pos >= stamps.size or abs(stamps[pos] - pred.stamp) > 1e-3:
            continue
        timing.steps += 1
        for k, v in (pred.timings_ms or {}).items():
            timing.components_ms[k] = timing.components_ms.get(k, 0.0) + float(v)
        sl = wins.at(pos)
        if sl.stop > sl.start:
            scores.put(np.arange(sl.start, sl.stop),
                       score_table(pred.table, wins.vehicle[sl], wins.true[sl], wins.valid[sl],
                                   f'{where} stamp {pred.stamp:.3f}', wins.heading[sl], wins.start[sl], limits))
            if keep_tables is not None and pos in keep_tables:
                kept[pos] = pred
    if seen == 0:
        raise EvaluationError(f'{where}: no prediction messages')
    return scores, timing, kept


def _stop_tqdm_monitor() -> None:
    """End tqdm's monitor thread before a fork: forking a process with threads can deadlock the child (a lock
    held by the thread stays held; Python 3.12 warns). tqdm starts a new one with its next bar."""
    from tqdm import tqdm
    if tqdm.monitor is not None:
        tqdm.monitor.exit()


# worker processes inherit these through fork (nothing is pickled but run lists and results)
_JOB: dict = {}


def _worker(task):
    method, i0, i1 = task
    scene, wins, runs, factory = _JOB['scene'], _JOB['wins'], _JOB['runs'], _JOB['factory']
    cache = _JOB.setdefault('predictors', {})
    if method not in cache:
        cache[method] = factory(method)
    scores, timing, _ = execute_runs(scene, wins, runs[method][i0:i1], cache[method], f'{scene.name} [{method}]',
                                     limits=_JOB['limits'])
    sel = np.flatnonzero(scores.found | np.isfinite(scores.ml).any(axis=1))
    return method, i0, i1, sel, scores.take(sel), timing


#: Methods whose prediction depends only on the last frames of each track (no posterior): for them a
#: protocol run from T-30 equals any longer run, so overlapping protocol runs are merged into one.
#: `test_eval_cli.py` checks protocol == stream for them on the real I-80 scene.
MEMORYLESS = ('cv', 'da')


def merge_runs(runs: list[Run]) -> list[Run]:
    """Union of overlapping protocol runs (same vehicle filter) as longer runs scoring all their times."""
    out: list[Run] = []
    for r in sorted(runs, key=lambda r: (r.vehicle is not None, r.vehicle or 0, r.start)):
        last = out[-1] if out else None
        if last is not None and last.vehicle == r.vehicle and r.start <= last.stop:
            out[-1] = Run(last.start, max(last.stop, r.stop), np.union1d(last.score_at, r.score_at), r.vehicle,
                          stream=True)
        else:
            out.append(Run(r.start, r.stop, r.score_at, r.vehicle))
    return out


def run_methods(scene: Scene, wins: Windows, methods: Sequence[str], factory: PredictorFactory, *, mode: str,
                isolate: bool = False, jobs: int = 1, keep_tables: set[int] | None = None,
                progress_desc: str | None = None,
                limits: Limits = LIMITS,
                tap: Callable[[str, np.ndarray, Predictions], None] | None = None,
                ) -> tuple[dict[str, Scores], dict[str, Timing], dict]:
    """Run every method over the scene's windows; returns scores, timings and kept tables (pos -> Predictions).

    `tap(method, sel, predictions)` sees every scored step (`execute_runs`); it runs in this process only, so
    it needs `jobs` 1."""
    from tqdm import tqdm
    if tap is not None and jobs > 1:
        raise EvaluationError(f'run_methods: a tap sees the predictions in this process only; got jobs={jobs}, '
                              'use jobs=1')
    base = plan_runs(scene, wins, mode, isolate)
    merged = merge_runs(base) if mode == 'protocol' else base
    runs = {m: merged if m in MEMORYLESS else base for m in methods}
    total = sum(r.steps for m in methods for r in runs[m])
    bar = tqdm(total=total, desc=progress_desc or scene.name, unit='step', disable=progress_desc == '',
               mininterval=1.0, leave=False)
    scores = {m: Scores.empty(len(wins)) for m in methods}
    timings = {m: Timing() for m in methods}
    kept: dict[str, dict[int, Predictions]] = {m: {} for m in methods}
    try:
        if jobs <= 1 or not base:
            for m in methods:
                s, t, k = execute_runs(scene, wins, runs[m], factory(m), f'{scene.name} [{m}]', keep_tables, bar,
                                       limits, tap=None if tap is None else _method_tap(tap, m))
                scores[m], timings[m], kept[m] = s, t, k
        else:
            import multiprocessing as mp
            # chunks: about 8 per worker per method so that the two cores stay busy to the end
            tasks = []
            for m in methods:
                n_chunks = max(1, min(len(runs[m]), 8 * jobs))
                bounds = np.linspace(0, len(runs[m]), n_chunks + 1).astype(int)
                tasks += [(m, int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
            _JOB.clear()
            _JOB.update(scene=scene, wins=wins, runs=runs, factory=factory, limits=limits)
            _stop_tqdm_monitor()
            ctx = mp.get_context('fork')
            with ctx.Pool(jobs, initializer=_limit_threads) as pool:
                for m, a, b, sel, s, t in pool.imap_unordered(_worker, tasks):
                    scores[m].put(sel, s)
                    timings[m].add(t)
                    bar.update(sum(r.steps for r in runs[m][a:b]))
            _JOB.clear()
            if keep_tables:
                # tables for pictures: rerun the few runs that end at a kept position, in this process
                for m in methods:
                    pick = [r for r in base if set(int(p) for p in r.score_at) & keep_tables and r.vehicle is None]
                    if pick:
                        _, _, kept[m] = execute_runs(scene, wins, pick, factory(m), f'{scene.name} [{m}]', keep_tables,
                                                     limits=limits)
    finally:
        bar.close()
    return scores, timings, kept


def _method_tap(tap: Callable[[str, np.ndarray, Predictions], None], method: str) -> RunTap:
    def run_tap(sel: np.ndarray, out: Predictions) -> None:
        tap(method, sel, out)
    return run_tap


def _limit_threads() -> None:
    """One thread per worker process (the workers already use every core); torch only if already loaded."""
    import sys
    torch = sys.modules.get('torch')
    if torch is not None:
        torch.set_num_threads(1)


# --------------------------------------------------------------------------- summaries

def summarise(scores: dict[str, Scores], mask: np.ndarray, ref: str = 'cv', change: np.ndarray | None = None,
              limits: Limits = LIMITS) -> dict:
    """Metrics of every method over the windows in `mask` (those every method predicted).

    `change` (the windows' change-lane labels) adds `true_goal_share`: the share of windows whose most likely
    goal has the family of the label (a lane change for a change-lane window, a follow goal otherwise).
    """
    out = {}
    for m, s in scores.items():
        rmse, counts = P.aggregate(s.ml[mask], 'rmse')
        fde, _ = P.aggregate(s.ml[mask], 'mean')
        out[m] = {'rmse': rmse, 'fde': fde, 'min_ade': P.aggregate(s.min_ade[mask])[0],
                  'min_fde': P.aggregate(s.min_fde[mask])[0], 'nll': P.aggregate(s.nll[mask])[0],
                  'counts': counts, 'goals_mean': float(s.goals[mask].mean()) if mask.any() else math.nan,
                  'rmse_lon': P.aggregate(s.lon[mask], 'rmse')[0], 'bias_lon': P.aggregate(s.lon[mask])[0],
                  'rmse_lat': P.aggregate(s.lat[mask], 'rmse')[0],
                  'coverage_50': calibration.coverage(s.d2[mask], calibration.Q50),
                  'coverage_95': calibration.coverage(s.d2[mask], calibration.Q95),
                  'coverage_mixture_95': P.aggregate(s.mix95[mask])[0],
                  'violations': feasibility.summary(s.viol[mask], s.vsteps[mask], accel_limit=limits[0],
                                                    jerk_limit=limits[1])}
        if change is not None:
            out[m]['true_goal_share'] = float((s.ml_change[mask] == change[mask]).mean()) if mask.any() else math.nan
    if ref in out:
        for m in out:
            with np.errstate(invalid='ignore', divide='ignore'):
                out[m]['rmse_ratio_' + ref] = out[m]['rmse'] / out[ref]['rmse']
    return out


@dataclass
class Evaluation:
    """Everything a report needs: windows of every scene, per-window scores and timings per method."""

    scenes: list[Scene]
    windows: list[Windows]
    scores: dict[str, Scores]  # concatenated over scenes
    timings: dict[str, Timing]
    settings: dict
    kept: dict = field(default_factory=dict)  # (scene index, pos) -> {method: Predictions}

    @property
    def methods(self) -> list[str]:
        return list(self.scores)

    def scene_index(self) -> np.ndarray:
        return np.concatenate([np.full(len(w), i) for i, w in enumerate(self.windows)]) if self.windows \
            else np.zeros(0, int)

    def common(self) -> np.ndarray:
        """Windows that every method predicted (exactly the same samples for every method)."""
        found = [s.found for s in self.scores.values()]
        return np.logical_and.reduce(found) if found else np.zeros(0, bool)

    def change(self) -> np.ndarray:
        return np.concatenate([w.change for w in self.windows]) if self.windows else np.zeros(0, bool)

    def full_horizon(self) -> np.ndarray:
        return np.concatenate([w.valid[:, -1] for w in self.windows]) if self.windows else np.zeros(0, bool)

    def limits(self) -> Limits:
        s = self.settings
        return float(s.get('accel_limit', ACCEL_LIMIT)), float(s.get('jerk_limit', JERK_LIMIT))

    def truth_violations(self) -> tuple[np.ndarray, np.ndarray]:
        """(counts (n, 4), steps (n, 2)) of the true future of every window, judged as the predictions are."""
        parts = [feasibility.violations(w.start, w.true, w.valid, w.heading, SCORE_DT, accel_limit=self.limits()[0],
                                        jerk_limit=self.limits()[1]) for w in self.windows]
        if not parts:
            return np.zeros((0, 4), np.int64), np.zeros((0, 2), np.int64)
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    def report(self) -> dict:
        """The JSON report (see docs/evaluation.md)."""
        common = self.common()
        change = self.change()
        scene_of = self.scene_index()
        truth = self.truth_violations()

        def stratum(mask):
            return _stratum(self.scores, mask, change, truth, self.limits())

        doc = {'windows': int(common.sum()), 'windows_total': int(common.size),
               'windows_full_horizon': int((common & self.full_horizon()).sum()),
               'data': sorted({s.data for s in self.scenes}), 'inputs': [s.name for s in self.scenes],
               'settings': self.settings,
               'methods': _jsonable(summarise(self.scores, common, change=change, limits=self.limits())),
               'ground_truth': _jsonable(_truth_block(truth, common, self.limits())),
               'calibration': {'levels': calibration.LEVELS.tolist(),
                               'reliability': {m: _jsonable(calibration.reliability(s.d2[common]))
                                               for m, s in self.scores.items()}},
               'strata': {'follow_lane': stratum(common & ~change), 'change_lane': stratum(common & change)},
               'by_site': {}, 'by_input': {},
               'full_horizon': stratum(common & self.full_horizon()),
               'missing': {m: int((~s.found).sum()) for m, s in self.scores.items()},
               'runtime': {m: {'steps': t.steps, 'wall_s': t.wall_s,
                               'ms_per_step': 1000.0 * t.wall_s / max(t.steps, 1),
                               'agents_per_step': t.agents / max(t.steps, 1),
                               'step_errors': t.errors, 'first_error': t.first_error,
                               'components_ms_per_step': t.per_step()} for m, t in self.timings.items()},
               'notes': sorted({n for s in self.scenes for n in s.notes})}
        for site in sorted({s.site for s in self.scenes}):
            sel = np.isin(scene_of, [i for i, s in enumerate(self.scenes) if s.site == site])
            doc['by_site'][site] = stratum(common & sel)
        for i, s in enumerate(self.scenes):
            doc['by_input'][s.name] = stratum(common & (scene_of == i))
        return doc


def _truth_block(truth: tuple[np.ndarray, np.ndarray], mask: np.ndarray, limits: tuple[float, float]) -> dict:
    return {'violations': feasibility.summary(truth[0][mask], truth[1][mask], accel_limit=limits[0],
                                              jerk_limit=limits[1])}


def _stratum(scores: dict[str, Scores], mask: np.ndarray, change: np.ndarray | None = None,
             truth: tuple[np.ndarray, np.ndarray] | None = None,
             limits: Limits = LIMITS) -> dict:
    out = {'windows': int(mask.sum()), 'methods': _jsonable(summarise(scores, mask, change=change, limits=limits))}
    if truth is not None:
        out['ground_truth'] = _jsonable(_truth_block(truth, mask, limits))
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def _scene_tap(tap: SceneTap, index: int, scene: Scene, wins: Windows):
    def method_tap(method: str, sel: np.ndarray, out: Predictions) -> None:
        tap(index, scene, wins, method, sel, out)
    return method_tap


def evaluate_scenes(scenes: Sequence[Scene], *, methods: Sequence[str] = METHODS,
                    factory: PredictorFactory | None = None, cfg: PredictorConfig | None = None,
                    mode: str = 'protocol', split: str | None = 'test', stride: int = 10, isolate: bool | str = False,
                    full_horizon: bool = False, targets: str = 'all', jobs: int = 1,
                    recorded: dict[int, Iterable] | None = None,
                    recorded_method: str = 'flash',
                    keep: Callable[[Scene, Windows], set[int]] | None = None,
                    progress: bool = True, limits: Limits = LIMITS,
                    select: Callable[[Scene, Windows], np.ndarray] | None = None,
                    tap: SceneTap | None = None, model=None) -> Evaluation:
    """Evaluate scenes; `recorded[i]` (prediction stream of scene i) replaces running `recorded_method`.

    Sites differ between scenes, so the default factory builds predictors per scene with
    `cfg.site` set to the scene's site.

    `isolate` predicts every vehicle without neighbours. `True` (fast): all vehicles of a frame
    in one predictor with `features.in_view = false` (no front or side agents, no stream trend), so no vehicle sees
    another (goals, profiles, trajectories and the posterior are per agent otherwise);
    `'exact'`: one predictor run per vehicle on frames holding only it (slow; the test
    `test_eval_isolate.py` checks that both agree).

    `select(scene, windows) -> keep (n,) bool` scores only some windows (a window's prediction does not
    depend on which others are scored, so a stratum's figures are unchanged; in protocol mode fewer
    prediction times are run). `tap(scene index, scene, windows, method, sel, predictions)` sees every
    scored step of the run methods (`execute_runs`; `jobs` 1 only), the scene being the one predicted
    (with `isolate`, its frames hold only the scored vehicles). `model`: the profile model of the default
    factory's predictors (default: `cfg.model_dir`'s).
    """
    if isolate not in (False, True, 'exact'):
        raise EvaluationError(f"isolate must be False, True or 'exact', got {isolate!r}")
    if factory is not None and model is not None:
        raise EvaluationError('evaluate_scenes: model is for the default factory; a custom factory makes its own')
    if isolate is True and factory is not None:
        raise EvaluationError("isolate=True needs the default predictor factory (it sets the neighbour counts to 0); "
                              "use isolate='exact' with a custom factory")
    if recorded is not None and mode != 'stream':
        raise EvaluationError('recorded predictions are a continuous stream: use --mode stream')
    all_scores: dict[str, list[Scores]] = {m: [] for m in methods}
    timings = {m: Timing() for m in methods}
    wins_list = []
    kept = {}
    for i, scene in enumerate(scenes):
        wins = scene_windows(scene, split, stride, full_horizon, targets)
        if select is not None:
            wins = wins.take(select(scene, wins))
        wins_list.append(wins)
        if isolate:
            scene = only_vehicles(scene, np.unique(wins.vehicle))  # nobody else matters when nobody interacts
        keep_pos = keep(scene, wins) if keep else None
        run_m = [m for m in methods if not (recorded is not None and i in recorded and m == recorded_method)]
        fac = factory
        if fac is None:
            c = copy.deepcopy(cfg or PredictorConfig())
            c.site = scene.site
            if isolate is True:
                c.features.in_view = False
            fac = default_factory(c, model=model)
        scene_tap = None if tap is None else _scene_tap(tap, i, scene, wins)
        s, t, k = run_methods(scene, wins, run_m, fac, mode=mode, isolate=isolate == 'exact', jobs=jobs,
                              keep_tables=keep_pos, progress_desc=None if progress else '',
                              limits=limits, tap=scene_tap) if run_m else ({}, {}, {})
        if recorded is not None and i in recorded:
            s[recorded_method], t[recorded_method], k[recorded_method] = score_recorded(
                scene, wins, recorded[i], f'{scene.name} [recorded]', keep_pos, limits)
        for m in methods:
            all_scores[m].append(s[m])
            timings[m].add(t[m])
        for m, tables in k.items():
            for pos, pred in tables.items():
                kept.setdefault((i, pos), {})[m] = pred
    settings = {'mode': mode, 'split': split or 'all', 'stride': stride, 'isolate': isolate,
                'full_horizon': full_horizon, 'targets': targets, 'accel_limit': limits[0], 'jerk_limit': limits[1],
                'recorded': recorded_method if recorded is not None else None, 'jobs': jobs}
    return Evaluation(scenes=list(scenes), windows=wins_list,
                      scores={m: Scores.concat(v) for m, v in all_scores.items()}, timings=timings,
                      settings=settings, kept=kept)
