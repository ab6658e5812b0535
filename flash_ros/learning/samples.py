"""Motion-profile samples (features, routing, target distances) from NGSIM tracks.

A sample is one (vehicle, frame t) of a split (`protocol.windows`: 3 s of history)
whose track also reaches t+50 (the full 5-s future: every target is known).

- Behaviour (which goal the vehicle actually took): *change-lane* if its NGSIM
  Lane_ID changes within the next 4 s (t+1 ... t+40, the protocol's label span;
  on US-101 lanes 6, 7 and 8 count as one lane, as `protocol.behaviour_labels`),
  with the target lane the RoadMap lane it is in 0.5 s after crossing the line
  (CHANGE_LEFT if the new Lane_ID is smaller, else CHANGE_RIGHT); otherwise
  *follow-lane* (FOLLOW_LANE on its current lane). A vehicle that changed lanes in
  the past 4 s but not in the next 4 s is following its new lane: that is the goal
  the node would route it to. (The protocol's two-sided label is used only for the
  stratified trajectory tables of the EVAL engineer.)
- Target: distance travelled along the path at 1..5 s, measured as the straight
  distance from the centre at t to the centre at t + 10 k. On the straight NGSIM
  lanes this equals the arc length along the target path to within a few cm (a
  3.7-m lane change over 100 m adds 7 cm) and, unlike a sum of per-frame steps, it
  does not accumulate the position measurement noise.
- Features: `features.profile_inputs` on the whole frame (every vehicle present,
  whatever its split, is a possible neighbour), with the start state of every agent
  computed by the predictor's own code (`track_state` -> `core.history.kinematics`) from
  the fields a bag carries: train/serve parity by construction.
- A partial file (the real US-101 subset: most vehicles of the road are absent) gets
  each vehicle's leader reconstructed from Space_Headway (`data.leaders`, as the
  converter does) and keeps follow-lane samples only (`follow_only`). Its stream trend
  (`layout.TREND_FIELDS`) is therefore that of the few vehicles present: the other subset
  vehicles in the frame and the reconstructed leaders, within the radius; most of the
  road's vehicles are not among them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flash_ros.config import FeatureConfig
from flash_ros.data import protocol
from flash_ros.data.leaders import is_leader
from flash_ros.frame import AgentState, GoalType
from flash_ros.motion import history
from flash_ros.motion.history import StartState
from flash_ros.profiles.features import profile_inputs
from flash_ros.profiles.layout import (
    HORIZONS,
    ProfileInputs,
    empty_inputs,
)

#: Frame offsets of the targets (1..5 s).
TARGET_OFFSETS = (10 * HORIZONS).astype(np.int64)
#: Frames after the first frame in the new lane at which the target lane is read.
TARGET_LANE_DELAY = 5


@dataclass
class SampleGoals:
    """The one goal each sample's vehicle took (the fields `profile_inputs` reads from a GoalSet)."""

    agent: np.ndarray
    goal_type: np.ndarray
    lane: np.ndarray


@dataclass
class Samples:
    """Profile samples: inputs, target distances (n, 5) [m], and where each came from."""

    inputs: ProfileInputs
    dist: np.ndarray
    vehicle: np.ndarray
    frame: np.ndarray
    source: np.ndarray  # str label of the file
    split: np.ndarray  # int8 protocol.SPLITS code (0 train, 1 val, 2 test)

    def __len__(self) -> int:
        return len(self.dist)

    def take(self, index) -> Samples:
        return Samples(self.inputs.take(index), self.dist[index], self.vehicle[index], self.frame[index],
                       self.source[index], self.split[index])

    def of_split(self, split: str) -> Samples:
        return self.take(self.split == protocol.SPLITS.index(split))

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        parts = [p for p in parts if len(p)]
        if not parts:
            return empty_samples()
        return Samples(ProfileInputs.concat([p.inputs for p in parts]), np.concatenate([p.dist for p in parts]),
                       *(np.concatenate([getattr(p, k) for p in parts])
                         for k in ('vehicle', 'frame', 'source', 'split')))

    def save(self, path) -> None:
        i = self.inputs
        np.savez_compressed(path, x=i.x, expert=i.expert, change=i.change, n_front=i.n_front, n_side=i.n_side,
                            dist=self.dist, vehicle=self.vehicle, frame=self.frame, source=self.source,
                            split=self.split)

    @staticmethod
    def load(path) -> Samples:
        with np.load(path, allow_pickle=False) as z:
            inputs = ProfileInputs(z['x'], z['expert'], z['change'], z['n_front'], z['n_side'])
            return Samples(inputs, z['dist'], z['vehicle'], z['frame'], z['source'], z['split'])


def empty_samples() -> Samples:
    return Samples(empty_inputs(0), np.zeros((0, 5)), np.zeros(0, np.int32), np.zeros(0, np.int32),
                   np.zeros(0, '<U1'), np.zeros(0, np.int8))


def _label_lane(lane: np.ndarray, site: str) -> np.ndarray:
    lane = lane.astype(np.int64)
    if site == 'us101':
        lane = np.where(np.isin(lane, (6, 7, 8)), 6, lane)
    return lane


def track_state(rows: np.ndarray, *, chunk: int = 100_000) -> StartState:
    """Start state of every row, computed as the predictor computes it (`history.kinematics`).

    Each row's history is the wire fields (`ngsim.objects_of`: what a bag carries) of its
    track's last HISTORY_LEN frames, so training sees what the node sees (train/serve parity,
    tested through the predictor).
    """
    from flash_ros.data.ngsim import objects_of

    obj = objects_of(rows)
    t = rows['t'].astype(np.float64)
    ox, oy = obj['x'].astype(np.float64), obj['y'].astype(np.float64)
    offsets = np.arange(-(history.HISTORY_LEN - 1), 1)
    parts = []
    for a in range(0, max(rows.size, 1), chunk):  # one (empty) chunk for no rows
        idx = np.arange(a, min(a + chunk, rows.size))
        win, found = protocol.lookup(rows, idx, offsets)
        ht = np.where(found, t[win], np.nan)
        parts.append(history.kinematics(ht, np.where(found, ox[win], np.nan), np.where(found, oy[win], np.nan),
                                        t[idx], obj['vx'][idx], obj['vy'][idx], obj['yaw'][idx]))
    return StartState(*(np.concatenate([getattr(p, k) for p in parts]) for k in ('speed', 'accel', 'yaw',
                                                                                  'mean_speed')))


def build_samples(rows: np.ndarray, roadmap, site: str, split: str | None = None, *, follow_stride: int = 10,
                  change_stride: int = 5, follow_only: bool = False, cfg: FeatureConfig | None = None,
                  source: str = '', split_labels: np.ndarray | None = None, progress=None) -> Samples:
    """Samples of one recording (one split, or all with `split=None`); see the module docstring.

    `rows` are TRACK_DTYPE of one whole file (the split uses its largest real vehicle id)
    unless `split_labels` gives the split of every row (a time-cut excerpt). Reconstructed
    leaders (`data.leaders`) among the rows are neighbours, never samples. `follow_only` drops
    the change-lane samples (a partial file's side vehicles are missing).
    """
    cfg = cfg or FeatureConfig()
    if rows.size == 0:
        return empty_samples()
    stride = int(np.gcd(follow_stride, change_stride))
    idx = protocol.windows(rows, split, stride=stride, labels=split_labels)
    idx = idx[~is_leader(rows['vehicle'][idx])]
    if split_labels is None:
        row_split = protocol.row_split_code(rows)
    else:
        lab_arr = np.asarray(split_labels)
        row_split = protocol.split_names_to_code(lab_arr) if lab_arr.dtype.kind in 'USO' else lab_arr.astype(np.int8)
    fut, ok = protocol.lookup(rows, idx, TARGET_OFFSETS)
    keep = ok.all(axis=1)
    idx, fut = idx[keep], fut[keep]
    # behaviour: first future frame (1..40) in a new (label) lane
    look, found = protocol.lookup(rows, idx, np.arange(1, protocol.LABEL_SPAN + 1))
    lab = _label_lane(rows['lane'], site)
    differs = found & (lab[look] != lab[idx][:, None])
    change = differs.any(axis=1)
    first = np.argmax(differs, axis=1) + 1  # frames ahead
    f_keep = np.where(change, rows['frame'][idx] % change_stride == 0, rows['frame'][idx] % follow_stride == 0)
    idx, fut, change, first = idx[f_keep], fut[f_keep], change[f_keep], first[f_keep]

    state = track_state(rows)
    speed, accel, yaw, mean_speed = state.speed, state.accel, state.yaw, state.mean_speed
    lane_idx = np.asarray(roadmap.lane_at(rows['x'], rows['y'], yaw), dtype=np.int64)
    tgt_at = _lookup_var(rows, idx, np.minimum(first + TARGET_LANE_DELAY, protocol.FUTURE))
    goal_lane = np.where(change, lane_idx[tgt_at], lane_idx[idx])
    new_lab = lab[_lookup_var(rows, idx, first)]
    goal_type = np.where(change, np.where(new_lab < lab[idx], int(GoalType.CHANGE_LEFT), int(GoalType.CHANGE_RIGHT)),
                         int(GoalType.FOLLOW_LANE))
    good = (lane_idx[idx] >= 0) & (goal_lane >= 0) & (~change | (goal_lane != lane_idx[idx]))
    idx, fut, change, goal_lane, goal_type = idx[good], fut[good], change[good], goal_lane[good], goal_type[good]

    p0 = np.stack([rows['x'][idx], rows['y'][idx]], axis=-1)
    pf = np.stack([rows['x'][fut], rows['y'][fut]], axis=-1)
    dist = np.linalg.norm(pf - p0[:, None, :], axis=-1)

    if follow_only:
        keep = ~change
        idx, fut, change, goal_lane, goal_type, dist = (v[keep] for v in (idx, fut, change, goal_lane, goal_type,
                                                                          dist))

    if idx.size == 0:
        return empty_samples()
    # group the samples by frame; every vehicle of the frame is an agent
    from flash_ros.data.ngsim import frame_groups

    order, starts = frame_groups(rows)
    ends = np.r_[starts[1:], order.size]
    group_of_row = np.empty(rows.size, np.int64)
    group_of_row[order] = np.repeat(np.arange(starts.size), ends - starts)
    pos_in_group = np.empty(rows.size, np.int64)
    pos_in_group[order] = np.arange(order.size) - np.repeat(starts, ends - starts)
    g = group_of_row[idx]
    s_order = np.argsort(g, kind='stable')
    g_sorted = g[s_order]
    bounds = np.flatnonzero(np.r_[True, g_sorted[1:] != g_sorted[:-1], True])
    parts, part_rows = [], []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        sel = s_order[a:b]
        grp = g_sorted[a]
        members = order[starts[grp]:ends[grp]]
        agents = AgentState(id=rows['vehicle'][members].astype(np.uint32), x=rows['x'][members],
                            y=rows['y'][members], yaw=yaw[members], speed=speed[members], accel=accel[members],
                            length=rows['length'][members].astype(np.float64),
                            width=rows['width'][members].astype(np.float64), cls=rows['cls'][members],
                            lane=lane_idx[members], mean_speed=mean_speed[members])
        goals = SampleGoals(pos_in_group[idx[sel]], goal_type[sel], goal_lane[sel])
        parts.append(profile_inputs(agents, goals, roadmap, cfg))
        part_rows.append(sel)
        if progress is not None:
            progress.update(1)
    sel_all = np.concatenate(part_rows)
    inputs = ProfileInputs.concat(parts)
    inv = np.empty_like(sel_all)
    inv[sel_all] = np.arange(sel_all.size)
    inputs = inputs.take(inv)
    return Samples(inputs, dist, rows['vehicle'][idx], rows['frame'][idx], np.full(idx.size, source),
                   row_split[idx])


def _lookup_var(rows: np.ndarray, idx: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Row of frame[idx] + offset (per sample) of the same track; the offsets must exist."""
    at = np.empty(idx.size, np.int64)
    for o in np.unique(offset):
        sel = offset == o
        a, f = protocol.lookup(rows, idx[sel], [int(o)])
        if not f.all():
            raise ValueError(f'build_samples: frame +{o} missing for {int((~f).sum())} samples')
        at[sel] = a[:, 0]
    return at


# --------------------------------------------------------------------------- sources

#: Bump when the sample definition changes, so stale caches are rebuilt.
SAMPLE_VERSION = 8  # 8: the stream-trend block (layout.FEATURE_LAYOUT 3); 7: speed gains (layout 2); 6: causal
#                      start state, leaders of partial files, side agents' side (layout.SIDE_FIELDS)
_SITE_KEYS = {'us101': ('us101', '0750am', '0805am', '0820am'), 'i80': ('i80', '0400', '0500', '0515')}


def site_of(path: Path) -> str:
    """NGSIM site of a file from its name (period names of BENCHMARK_PROTOCOL.md or the site name)."""
    name = Path(path).name.lower().replace('-', '').replace('_', '')
    for site, keys in _SITE_KEYS.items():
        if any(k in name for k in keys):
            return site
    raise ValueError(f'{path}: cannot tell the site (us101 or i80) from the file name')


def replica_files(folder: Path) -> list[Path]:
    """The full replica files of a folder, else its committed samples."""
    files = sorted(Path(folder).glob('trajectories-*.txt*')) or sorted(Path(folder).glob('sample-*.txt*'))
    if not files:
        raise FileNotFoundError(f'{folder}: no trajectories-*.txt.gz or sample-*.txt.gz replica files')
    return files


def source_label(stem: str, *, real: bool, smooth: int = 0) -> str:
    """The `source` label of a file's samples, also its key in `load_sources`: `real:<stem>` (a partial real file,
    leaders reconstructed) or `replica:<stem>`, with `:smooth<k>` for a smoothed copy (`samples_of_file`)."""
    return ('real:' if real else 'replica:') + stem + (f':smooth{smooth}' if smooth else '')


#: Key prefix of a partial real file's change-lane samples (`samples_of_file` with `changes`).
CHANGES_PREFIX = 'changes:'


def is_smoothed_copy(label: str) -> bool:
    """True for the label of a smoothed copy (`source_label` with `smooth`)."""
    return ':smooth' in label


def samples_of_file(path: Path, *, leaders: bool, follow_stride: int, change_stride: int,
                    cache: Path | None = None, rebuild: bool = False, site: str | None = None,
                    smooth: int = 0, changes: bool = False) -> Samples:
    """Samples of every split of one NGSIM file, cached as npz under `cache`.

    `leaders` (a partial file such as the real US-101 subset): each vehicle's leader is
    reconstructed from Space_Headway (`data.leaders`), exactly as `ngsim_to_bag
    --leaders-from-headway` puts it into a bag, and only follow-lane samples are kept (the
    side vehicles of a lane change are missing from such a file). `smooth` > 0: the
    recording as a smoothing source would publish it, positions averaged over `smooth`
    centred frames (`kinematics.smoothed_positions`; training only), labelled `...:smooth<k>`.
    `changes` (with `leaders`): the partial file's change-lane samples alone instead, labelled
    `changes:<stem>`; their side agents are the file's vehicles only (`train --real-changes`).
    """
    from flash_ros.data.kinematics import smoothed_positions
    from flash_ros.data.leaders import with_leaders
    from flash_ros.data.ngsim import read_ngsim
    from flash_ros.map.roadmap import RoadMap

    path = Path(path)
    site = site or site_of(path)
    stem = path.name.split('.')[0]
    if changes and (not leaders or smooth):
        raise ValueError(f'{path}: change-lane samples alone are built for a partial file (leaders), unsmoothed')
    kind = ('leaders' if leaders else 'scene') + (f'_smooth{smooth}' if smooth else '')
    kind += '_changes' if changes else ''
    tag = f'{stem}_v{SAMPLE_VERSION}_f{follow_stride}_c{change_stride}_{kind}.npz'
    cpath = Path(cache) / tag if cache else None
    if cpath is not None and cpath.is_file() and not rebuild:
        return Samples.load(cpath)
    roadmap = RoadMap.for_site(site)
    tracks = read_ngsim(path, site=site)
    if leaders:
        tracks = with_leaders(tracks, path, roadmap)
    rows = smoothed_positions(tracks.rows, smooth) if smooth else tracks.rows
    label = CHANGES_PREFIX + stem if changes else source_label(stem, real=leaders, smooth=smooth)
    out = build_samples(rows, roadmap, site, None, follow_stride=follow_stride, change_stride=change_stride,
                        follow_only=leaders and not changes, source=label)
    if changes:
        out = out.take(out.inputs.change)
    if cpath is not None:
        cpath.parent.mkdir(parents=True, exist_ok=True)
        out.save(cpath)
    return out


#: Sample cache folder of `train` and `eval_profiles` (git-ignored).
DEFAULT_CACHE = Path('data/profiles')


def add_source_arguments(parser) -> None:
    """The sample-source options of `train` and `eval_profiles`: the same files, strides and cache give the same
    samples (and the same cache entries) to both."""
    parser.add_argument('--replica', type=Path,
                        help='folder of replica files (simulated; trajectories-*.txt.gz or sample-*.txt.gz)')
    parser.add_argument('--us101', type=Path, help='real US-101 subset CSV (leaders reconstructed from Space_Headway)')
    parser.add_argument('--cache', type=Path, default=DEFAULT_CACHE, help='sample cache folder (git-ignored)')
    parser.add_argument('--follow-stride', type=int, default=10, help='frame stride of follow-lane samples')
    parser.add_argument('--change-stride', type=int, default=5, help='frame stride of change-lane samples')


def sources_of_args(args, rebuild: bool = False) -> dict[str, Samples]:
    """`load_sources` with the options of `add_source_arguments` (and `--smooth-frames` where a tool has it)."""
    return load_sources(args.replica, args.us101, args.cache, follow_stride=args.follow_stride,
                        change_stride=args.change_stride, rebuild=rebuild, smooth=getattr(args, 'smooth_frames', ()),
                        real_changes=bool(getattr(args, 'real_changes', 0)))


def load_sources(replica: Path | None, us101: Path | None, cache: Path | None, *, follow_stride: int,
                 change_stride: int, rebuild: bool = False, smooth=(),
                 real_changes: bool = False) -> dict[str, Samples]:
    """Samples of all replica files (whole scenes) and of the real US-101 subset (with its reconstructed leaders);
    `smooth`: the real subset once more for each of these centred smoothing windows [frames]; `real_changes`: the
    real subset's change-lane samples too, as their own source (`samples_of_file`)."""
    from tqdm import tqdm

    jobs = []
    if replica is not None:
        jobs += [(source_label(p.name.split('.')[0], real=False), p, True, 0, False) for p in replica_files(replica)]
    if us101 is not None:
        stem = Path(us101).name.split('.')[0]
        jobs += [(source_label(stem, real=True, smooth=int(k)), Path(us101), False, int(k), False)
                 for k in (0, *smooth)]
        if real_changes:
            jobs.append((CHANGES_PREFIX + stem, Path(us101), False, 0, True))
    out = {}
    for key, path, nb, k, changes in tqdm(jobs, desc='samples', unit='file'):
        out[key] = samples_of_file(path, leaders=not nb, follow_stride=follow_stride, change_stride=change_stride,
                                   cache=cache, rebuild=rebuild, site='us101' if not nb else None, smooth=k,
                                   changes=changes)
    return out
