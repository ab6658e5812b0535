"""`ngsim_to_bag`: NGSIM trajectory file(s) -> one rosbag2 MCAP bag of object tables.

Example: ngsim_to_bag --site i80 --split test --start 60 --duration 30 -o out/i80_test \
    data/replica/trajectories-0400-0415.txt.gz

Every input is read whole (read_ngsim validates each row; --lenient skips bad ones), its
vehicles get the protocol's split from the *full* file (so a time window never moves a
vehicle across splits), then the split and time-window filters apply, and the frames are
written in time order. The bag is built in a temporary folder and renamed at the end: on
any error no output is left behind and the exit status is 1 (2 for bad arguments).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from flash_ros.data.leaders import LeaderError, follower_of, is_leader, with_leaders
from flash_ros.data.ngsim import NgsimError, Tracks, frame_groups, frames, read_ngsim
from flash_ros.ros import bag as bagio

SPLIT_CHOICES = ('train', 'val', 'test', 'all')


def max_ids(tracks: Tracks, override: int | None = None) -> np.ndarray:
    """Largest Vehicle_ID of each period (the protocol's M), or `override` for an excerpt of a bigger file."""
    rows = tracks.rows
    real = ~is_leader(rows['vehicle'])
    max_id = np.zeros(len(tracks.periods), np.int64)
    np.maximum.at(max_id, rows['period'][real], rows['vehicle'][real].astype(np.int64))
    if override is not None:
        if override < max_id.max():
            raise NgsimError(f'{tracks.source}:0: --max-id {override} is below the largest Vehicle_ID {max_id.max()}')
        max_id[:] = override
    return max_id


def split_labels(tracks: Tracks, max_id: np.ndarray) -> np.ndarray:
    """Protocol split name of every row (split_of with the M of the row's period; a reconstructed leader has its
    follower's)."""
    from flash_ros.data.protocol import split_of

    rows = tracks.rows
    return split_of(follower_of(rows['vehicle']), max_id[rows['period']])


def select(tracks: Tracks, split: str, start: float | None, duration: float | None, max_id_override: int | None = None,
           period: str | None = None):
    """Rows kept by the split, recording and time-window filters, plus per-recording metadata (every vehicle's split).

    The window is relative to each recording's first frame; `period` keeps one recording by name.
    """
    rows = tracks.rows
    if period is not None and period not in tracks.periods:
        raise NgsimError(f'{tracks.source}:0: no recording {period!r} (has {", ".join(map(repr, tracks.periods))})')
    max_id = max_ids(tracks, max_id_override)
    labels = split_labels(tracks, max_id)
    keep = np.ones(rows.size, bool) if split == 'all' else labels == split
    recordings = []
    for p, name in enumerate(tracks.periods):
        in_p = rows['period'] == p
        if period is not None and name != period:
            keep &= ~in_p
            continue
        if not in_p.any():
            continue
        t0 = float(rows['t'][in_p].min())
        lo = t0 + (start or 0.0)
        hi = lo + duration if duration is not None else np.inf
        win = in_p & (rows['t'] >= lo - 1e-6) & (rows['t'] < hi - 1e-6)
        keep &= ~in_p | win
        sel = keep & in_p
        vids, first = np.unique(rows['vehicle'][sel & ~is_leader(rows['vehicle'])], return_index=True)
        vlabels = labels[sel & ~is_leader(rows['vehicle'])][first]
        recordings.append({
            'source': tracks.source, 'period': name, 'file_start': t0,
            'max_vehicle_id': int(max_id[p]),
            'start': float(rows['t'][sel].min()) if sel.any() else None,
            'end': float(rows['t'][sel].max()) if sel.any() else None,
            'rows': int(sel.sum()), 'lane_source': tracks.lane_source, 'skipped_rows': tracks.skipped,
            'split': {s: vids[vlabels == s].astype(int).tolist() for s in ('train', 'val', 'test')},
        })
    return (rows if keep.all() else rows[keep]), recordings


def convert(inputs: list[Path], out: Path, *, site: str, split: str = 'all', start: float | None = None,
            duration: float | None = None, strict: bool = True, overwrite: bool = False, data: str = '',
            description: str = '', roadmap=None, progress: bool = True, max_id: int | None = None,
            sort: bool = False, period: str | None = None, leaders_from_headway: bool = False, fmt: str = 'table',
            log=print) -> dict:
    """Library form of the CLI; returns the bag's metadata dict (plus 'counts' and 'seconds')."""
    t_start = time.perf_counter()
    parts, recordings, sources, egos, leaders = [], [], [], [], ''
    if roadmap is None:
        roadmap = _load_map(site, log)
    for path in inputs:
        log(f'reading {path}')
        tracks = read_ngsim(path, site=site, strict=strict, roadmap=roadmap, sort=sort)
        if tracks.skipped:
            log(f'  lenient: skipped {tracks.skipped} bad row(s); first: {tracks.errors[0]}')
        if leaders_from_headway:
            if roadmap is None:
                raise NgsimError(f'{path}:0: --leaders-from-headway needs the {site} map')
            n_real = len(tracks)
            tracks = with_leaders(tracks, path, roadmap)
            leaders = tracks.leaders
            log(f'  leaders: {len(tracks) - n_real} rows reconstructed from Space_Headway')
        egos.extend(int(v) for v in tracks.egos)
        rows, recs = select(tracks, split, start, duration, max_id, period)
        sources.append({'path': str(path), 'rows_read': len(tracks), 'skipped_rows': tracks.skipped,
                        'periods': tracks.periods, 'lane_source': tracks.lane_source})
        recordings.extend(recs)
        del tracks  # only the kept rows stay in memory
        # one part per recording: recordings are written in time order, whatever their period index
        bounds = np.flatnonzero(np.r_[True, rows['period'][1:] != rows['period'][:-1], True])
        parts.extend(rows[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True))
    if not parts:
        raise NgsimError(f'{inputs[0]}:0: no rows left after --split {split} and the time window')
    parts.sort(key=lambda r: float(r['t'].min()))
    for a, b in zip(parts, parts[1:], strict=False):
        if b['t'].min() <= a['t'].max():
            raise NgsimError(f'recordings overlap in time ({a["t"].min():.1f}-{a["t"].max():.1f} s and '
                             f'{b["t"].min():.1f}-{b["t"].max():.1f} s): convert them into separate bags '
                             '(--period NAME)')
    n_frames = sum(frame_groups(r)[1].size for r in parts)
    n_rows = sum(r.size for r in parts)
    meta = {'site': site, 'split_filter': split, 'window': {'start': start, 'duration': duration}, 'data': data,
            'description': description, 'split': flat_split(recordings, inputs[0]),
            'sources': sources, 'recordings': recordings, 'frame_id': 'map', 'units': 'SI, map frame, vehicle centre',
            'converter': 'flash_ros ngsim_to_bag', 'leaders': leaders, 'egos': sorted(set(egos))}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=n_frames, unit='frame', desc=f'writing {out.name}', file=sys.stderr, mininterval=0.5)

    def all_frames():
        for r in parts:
            yield from frames(r)

    try:
        counts = bagio.write_bag(out, all_frames(), site=site, metadata=meta, roadmap=roadmap, overwrite=overwrite,
                                 on_frame=(lambda _f: bar.update(1)) if bar is not None else None, fmt=fmt)
    finally:
        if bar is not None:
            bar.close()
    meta['counts'] = counts
    meta['rows'] = n_rows
    meta['seconds'] = time.perf_counter() - t_start
    return meta


def flat_split(recordings: list[dict], where: Path) -> dict[str, str]:
    """vehicle id (as a JSON key) -> split name over all recordings; an id in two splits is an error."""
    out: dict[str, str] = {}
    for rec in recordings:
        for name, ids in rec['split'].items():
            for v in ids:
                if out.setdefault(str(v), name) != name:
                    raise NgsimError(f'{where}:0: vehicle {v} is {out[str(v)]} in one recording and {name} in another: '
                                     'convert the recordings into separate bags (--period NAME)')
    return out


def _load_map(site: str, log):
    """The site's RoadMap for the latched /map/markers topic (skipped, with a note, if it cannot be loaded)."""
    try:
        from flash_ros.map.roadmap import RoadMap

        return RoadMap.for_site(site)
    except Exception as exc:  # the map is an extra for viewers; the objects are the contract
        log(f'note: no /map/markers topic: cannot load the {site} map ({type(exc).__name__}: {exc})')
        return None


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='ngsim_to_bag', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('inputs', nargs='+', type=Path, metavar='INPUT',
                   help='NGSIM file(s): raw 18-column text, portal CSV or partial CSV with header; plain or .gz')
    p.add_argument('-o', '--output', required=True, type=Path, metavar='OUT_BAG', help='output bag folder')
    p.add_argument('--site', required=True, choices=('i80', 'us101'), help='NGSIM site (map, portal Location filter)')
    p.add_argument('--split', default='all', choices=SPLIT_CHOICES, help='keep one protocol split (default all)')
    p.add_argument('--start', type=float, default=None, metavar='S', help='window start, s after the first frame')
    p.add_argument('--duration', type=float, default=None, metavar='S', help='window length [s]')
    p.add_argument('--max-id', type=int, default=None, metavar='M',
                   help="the full recording's largest Vehicle_ID, for the split of an excerpt (default: the input's)")
    p.add_argument('--period', default=None, metavar='NAME',
                   help="keep one recording of a multi-recording file (its Period value, e.g. '0805am-0820am')")
    p.add_argument('--sort', action='store_true',
                   help='accept rows in any order (e.g. a shuffled portal export); only duplicates are errors')
    p.add_argument('--lenient', action='store_true', help='skip bad rows (count them) instead of failing')
    p.add_argument('--overwrite', action='store_true', help='replace an existing output bag')
    p.add_argument('--format', default='table', choices=tuple(bagio.FORMATS), dest='fmt',
                   help='message type of /objects: table (sensor_msgs/PointCloud2 object table, the default: '
                        'the node\'s default input), flash (flash_msgs/TrackedObjects) or autoware '
                        '(autoware_perception_msgs/TrackedObjects)')
    p.add_argument('--data', default='', help="what the data is, stored in the metadata and shown by `evaluate`: "
                   "'real NGSIM' or 'simulated replica'")
    p.add_argument('--description', default='', help='free text stored in the metadata')
    p.add_argument('--leaders-from-headway', action='store_true',
                   help="add each vehicle's leader, reconstructed from Space_Headway, where the file lacks it "
                   '(partial files such as the real US-101 subset; see flash_ros.data.leaders)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.start is not None and args.start < 0 or args.duration is not None and args.duration <= 0:
        parser().error('--start must be >= 0 and --duration > 0')
    try:
        meta = convert(args.inputs, args.output, site=args.site, split=args.split, start=args.start,
                       duration=args.duration, strict=not args.lenient, overwrite=args.overwrite, data=args.data,
                       description=args.description,
                       progress=not args.no_progress, max_id=args.max_id, sort=args.sort,
                       period=args.period, leaders_from_headway=args.leaders_from_headway, fmt=args.fmt,
                       log=lambda m: print(m, file=sys.stderr))
    except (NgsimError, LeaderError, bagio.BagError, FileNotFoundError) as exc:
        print(f'ngsim_to_bag: error: {exc}', file=sys.stderr)
        return 1
    n = meta['rows']
    print(f'wrote {args.output}: {meta["counts"]} ({n} rows in {meta["seconds"]:.1f} s, '
          f'{n / meta["seconds"]:.0f} rows/s)', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
