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
  does not accumulate the position noise (0.3 ft per frame in the replica).
- Features: `features.profile_inputs` on the whole frame (every vehicle present,
  whatever its split, is a possible neighbour), with causal kinematics
  (`features.causal_track_kinematics`: speed and acceleration from the last 2 s of
  positions), the same numbers the node computes from its own history.
- `neighbours=False` (the real US-101 subset: most vehicles of the road are absent)
  keeps the ego block only and routes every follow sample to the 0-front expert,
  unless `headway` (the file's Space_Headway, metres) is given: then the one
  neighbour the subset records, the preceding vehicle, becomes front agent 0
  (`leader_from_headway`) and the sample goes to the 1-front expert.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flash_ros.config import FeatureConfig
from flash_ros.core.frame import AgentState, GoalType
from flash_ros.data import protocol
from flash_ros.profiles.features import causal_track_kinematics, profile_inputs
from flash_ros.profiles.layout import (
    FRONT_START,
    HORIZONS,
    N_EGO,
    N_FEATURES,
    N_FRONT,
    ProfileInputs,
    class_code,
    empty_inputs,
    expert_index,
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


def track_kinematics(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Causal speed, acceleration and heading of every row (per contiguous track segment)."""
    return track_kinematics_xy(rows, rows['x'], rows['y'])


def track_mean_speeds(rows: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """(n, W) causal mean speeds of every row over layout.MEAN_SPEED_WINDOWS (fitted `speed` as the fallback)."""
    from flash_ros.data.ngsim import segments
    from flash_ros.profiles.features import causal_track_mean_speeds

    start, length = segments(rows)
    return causal_track_mean_speeds(rows['x'].astype(np.float64), rows['y'].astype(np.float64), start, length, speed)


def build_samples(rows: np.ndarray, roadmap, site: str, split: str | None = None, *, follow_stride: int = 10,
                  change_stride: int = 5, neighbours: bool = True, cfg: FeatureConfig | None = None,
                  source: str = '', split_labels: np.ndarray | None = None, headway: np.ndarray | None = None,
                  progress=None) -> Samples:
    """Samples of one recording (one split, or all with `split=None`); see the module docstring.

    `rows` are TRACK_DTYPE of one whole file (the split uses its largest vehicle id)
    unless `split_labels` gives the split of every row (a time-cut excerpt).
    """
    cfg = cfg or FeatureConfig()
    if rows.size == 0:
        return empty_samples()
    stride = int(np.gcd(follow_stride, change_stride))
    idx = protocol.windows(rows, split, stride=stride, labels=split_labels)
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

    speed, accel, yaw = track_kinematics(rows)
    mean_speed = track_mean_speeds(rows, speed)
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

    if not neighbours:
        keep = ~change
        idx, dist = idx[keep], dist[keep]
        x = np.zeros((idx.size, N_FEATURES), np.float32)
        x[:, :N_EGO] = np.column_stack([speed[idx], accel[idx], class_code(rows['cls'][idx]), mean_speed[idx]])
        n_front = np.zeros(idx.size, np.int64)
        if headway is not None:
            block, ok = leader_from_headway(rows, headway, idx, cfg.radius, cfg.min_front_gap)
            x[ok, FRONT_START:FRONT_START + N_FRONT] = block[ok]
            n_front = ok.astype(np.int64)
        zeros = np.zeros(idx.size, np.int64)
        inputs = ProfileInputs(x, expert_index(np.zeros(idx.size, bool), n_front, zeros), np.zeros(idx.size, bool),
                               n_front, zeros)
        return Samples(inputs, dist, rows['vehicle'][idx], rows['frame'][idx], np.full(idx.size, source),
                       row_split[idx])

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


#: Largest change of the front-to-front gap between frames [m] that is still the same leader.
LEADER_JUMP = 2.0


def leader_from_headway(rows: np.ndarray, headway: np.ndarray, idx: np.ndarray, radius: float,
                        min_gap: float = -np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Front-agent block (n, 4) of the preceding vehicle from Space_Headway, and where it is valid.

    The leader's front is `headway` metres ahead of the vehicle's front along the road
    (+x: the NGSIM lanes are straight); its speed and acceleration are the causal
    kinematics of that point, the same fit as every other agent's. Valid where the
    gap is in (0, radius] and steady (no jump above LEADER_JUMP between frames) over the
    whole 2-s fit window, i.e. the same leader throughout. Its class and length are
    unknown: a car of the reader's default length (`ngsim.DEFAULT_LENGTH_M`).
    """
    from flash_ros.data.ngsim import DEFAULT_LENGTH_M
    from flash_ros.profiles.features import KIN_WINDOW

    front_x = rows['x'] + 0.5 * rows['length'] * np.cos(rows['yaw'])
    lead_x = front_x + headway
    ls, la, _ = track_kinematics_xy(rows, lead_x, rows['y'].astype(np.float64))
    win, found = protocol.lookup(rows, idx, np.arange(-(KIN_WINDOW - 1), 1))
    g = headway[win]
    ok = found.all(axis=1) & (np.abs(np.diff(g, axis=1)).max(axis=1) < LEADER_JUMP) & (g > 0).all(axis=1)
    ok &= (headway[idx] <= radius) & (headway[idx] - DEFAULT_LENGTH_M >= min_gap)  # as features.profile_inputs
    block = np.stack([ls[idx], la[idx], np.full(idx.size, 2.0), headway[idx] - DEFAULT_LENGTH_M], axis=1)
    return block.astype(np.float32), ok


def track_kinematics_xy(rows: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Causal kinematics of arbitrary per-row points (x, y) along the rows' track segments."""
    from flash_ros.data.ngsim import segments

    start, length = segments(rows)
    return causal_track_kinematics(np.asarray(x, np.float64), np.asarray(y, np.float64), start, length,
                                   rows['yaw'].astype(np.float64))


def space_headway(path: Path, rows: np.ndarray) -> np.ndarray | None:
    """Space_Headway of every row [m] (front-to-front gap to the preceding vehicle, 0 if none).

    Read from the file's own column (the reader does not keep it), matched to `rows`
    by (Vehicle_ID, Frame_ID); None if the file has no such header column.
    """
    import gzip

    opener = gzip.open if str(path).endswith('.gz') else open
    with opener(path, 'rt') as fh:
        header = [h.strip() for h in fh.readline().split(',')]
        if 'Space_Headway' not in header:
            return None
        cols = [header.index(c) for c in ('Vehicle_ID', 'Frame_ID', 'Space_Headway')]
        table = np.loadtxt(fh, delimiter=',', usecols=cols, ndmin=2)
    key = table[:, 0].astype(np.int64) * (1 << 32) + table[:, 1].astype(np.int64)
    order = np.argsort(key)
    want = rows['vehicle'].astype(np.int64) * (1 << 32) + rows['frame'].astype(np.int64)
    pos = np.minimum(np.searchsorted(key[order], want), key.size - 1)
    hit = key[order][pos] == want
    if not hit.all():
        raise ValueError(f'{path}: Space_Headway missing for {int((~hit).sum())} rows')
    return np.maximum(table[order[pos], 2], 0.0) * 0.3048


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
SAMPLE_VERSION = 5  # 5: side agents carry which neighbouring side they are on (layout.SIDE_FIELDS)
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


def samples_of_file(path: Path, *, neighbours: bool, follow_stride: int, change_stride: int,
                    cache: Path | None = None, rebuild: bool = False, site: str | None = None) -> Samples:
    """Samples of every split of one NGSIM file, cached as npz under `cache`."""
    from flash_ros.data.ngsim import read_ngsim
    from flash_ros.map.roadmap import RoadMap

    path = Path(path)
    site = site or site_of(path)
    stem = path.name.split('.')[0]
    tag = f'{stem}_v{SAMPLE_VERSION}_f{follow_stride}_c{change_stride}_{"n" if neighbours else "leader"}.npz'
    cpath = Path(cache) / tag if cache else None
    if cpath is not None and cpath.is_file() and not rebuild:
        return Samples.load(cpath)
    rows = read_ngsim(path, site=site).rows
    label = ('replica:' if neighbours else 'real:') + stem
    headway = None if neighbours else space_headway(path, rows)
    out = build_samples(rows, RoadMap.for_site(site), site, None, follow_stride=follow_stride,
                        change_stride=change_stride, neighbours=neighbours, source=label, headway=headway)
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
    parser.add_argument('--us101', type=Path, help='real US-101 subset CSV (no neighbours)')
    parser.add_argument('--cache', type=Path, default=DEFAULT_CACHE, help='sample cache folder (git-ignored)')
    parser.add_argument('--follow-stride', type=int, default=10, help='frame stride of follow-lane samples')
    parser.add_argument('--change-stride', type=int, default=5, help='frame stride of change-lane samples')


def sources_of_args(args, rebuild: bool = False) -> dict[str, Samples]:
    """`load_sources` with the options of `add_source_arguments`."""
    return load_sources(args.replica, args.us101, args.cache, follow_stride=args.follow_stride,
                        change_stride=args.change_stride, rebuild=rebuild)


def load_sources(replica: Path | None, us101: Path | None, cache: Path | None, *, follow_stride: int,
                 change_stride: int, rebuild: bool = False) -> dict[str, Samples]:
    """Samples of all replica files (with neighbours) and of the real US-101 subset (without)."""
    from tqdm import tqdm

    jobs = []
    if replica is not None:
        jobs += [(f'replica:{p.name.split(".")[0]}', p, True) for p in replica_files(replica)]
    if us101 is not None:
        jobs.append((f'real:{Path(us101).name.split(".")[0]}', Path(us101), False))
    out = {}
    for key, path, nb in tqdm(jobs, desc='samples', unit='file'):
        out[key] = samples_of_file(path, neighbours=nb, follow_stride=follow_stride, change_stride=change_stride,
                                   cache=cache, rebuild=rebuild, site='us101' if not nb else None)
    return out
