"""In-process cost of the node's wire formats for one frame: the input decoder and each output writer.

Runs the real Predictor (installed params, site i80) over bags/i80_real_scene with the first --agents
vehicles by id, then times, on the last --frames frames (each call --repeat times, the fastest kept, then
the median over frames), on one pinned core with the node's heap setting (`keep_heap`):
  decode    codec.decode_objects of the frame's PointCloud2 (our own layout: `codec._own_layout`) and
            of the same table in another field order (the generic path)
  decode_autoware  autoware.decode_tracked of the frame as a TrackedObjects (~/input/objects with
            input_type autoware; its objects share a layout: read as records) with the extras the
            Autoware output copies back, and the generic path (rosbags' objects, `tracked_to_frame`)
  table     codec.encode_predictions (~/output/predictions)
  typed     typed.encode_predicted_agents (~/output/objects)
  autoware  autoware.encode_predicted_objects (~/output/predicted_objects)
Back to back, so warm caches: the node, idle between frames, pays more (docs/BENCHMARKS.md).
Needs `source install/setup.sh` (the interface packages' .msg files).

    python benchmarks/bench_node_io.py [--agents 150] [--frames 20] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import load_config  # noqa: E402
from flash_ros.frame import Frame  # noqa: E402
from flash_ros.ros import autoware, codec, typed  # noqa: E402
from flash_ros.ros import bag as bagio  # noqa: E402
from flash_ros.ros.node import keep_heap, load_predictor  # noqa: E402


def _fastest_ms(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def _calls(frame: Frame, pred, predictor, cfg, ids) -> dict[str, Callable[[], object]]:
    """The timed calls of one frame and its prediction."""
    raw = codec.encode_objects(frame)
    msg = codec.objects_msg(frame)
    msg.fields = msg.fields[::-1]  # the same table in another field order: not our own layout
    other = codec.serialize(msg, codec.POINTCLOUD2)
    steps = typed.steps_of(pred.table)
    stamp = (int(frame.stamp), 0)
    tracked = autoware.encode_tracked_objects(frame)

    def generic():
        with np.errstate(all='ignore'):
            return autoware.tracked_to_frame(codec.TYPESTORE.deserialize_cdr(tracked, autoware.TRACKED_OBJECTS),
                                             ids, extras=autoware.Extras())
    return {
        'decode': lambda: codec.decode_objects(raw),
        'decode_generic': lambda: codec.decode_objects(other),
        'decode_autoware': lambda: autoware.decode_tracked(tracked, ids, extras=autoware.Extras()),
        'decode_autoware_generic': generic,
        'table': lambda: codec.encode_predictions(pred, header_stamp=stamp),
        'typed': lambda: typed.encode_predicted_agents(pred, predictor.last_agents, predictor.last_objects,
                                                       header_stamp=stamp, steps=steps, output_dt=cfg.output_dt),
        'autoware': lambda: autoware.encode_predicted_objects(pred, frame.objects, ids, header_stamp=stamp,
                                                              steps=steps, output_dt=cfg.output_dt),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'i80_real_scene')
    ap.add_argument('--agents', type=int, default=150)
    ap.add_argument('--frames', type=int, default=20, help='timed frames (the last ones of the bag)')
    ap.add_argument('--repeat', type=int, default=5)
    args = ap.parse_args()
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    heap = keep_heap()
    cfg = load_config(ROOT / 'config' / 'predictor.yaml', overrides={'site': 'i80'})
    predictor = load_predictor(cfg)
    typed.warm_kernels()
    frames = [Frame(f.stamp, np.sort(f.objects, order='id')[:args.agents], f.frame_id)
              for f in bagio.read_frames(args.bag)]
    ids = autoware.UuidIds(drop_after=cfg.drop_after)
    times: dict[str, list[float]] = {k: [] for k in ('decode', 'decode_generic', 'decode_autoware',
                                                     'decode_autoware_generic', 'table', 'typed', 'autoware')}
    sizes: dict[str, int] = {}
    for i, frame in enumerate(frames):
        pred = predictor.step(frame)
        if i < len(frames) - args.frames:
            continue
        writers = _calls(frame, pred, predictor, cfg, ids)
        for name, fn in writers.items():
            out = fn()
            sizes[name] = len(out) if isinstance(out, bytes) else int(out.objects.size)
            times[name].append(_fastest_ms(fn, args.repeat))
    commit = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', 'HEAD'], capture_output=True,
                            text=True).stdout.strip()
    print(json.dumps({
        'data': f'real NGSIM {args.bag.name}, first {args.agents} vehicles by id, last {args.frames} frames',
        'median_ms': {k: round(float(np.median(v)), 3) for k, v in times.items()},
        'max_ms': {k: round(float(np.max(v)), 3) for k, v in times.items()},
        'size_last_frame (bytes; decode: objects)': sizes, 'heap': heap, 'commit': commit,
        'machine': f'{os.cpu_count()} cores, no GPU, one pinned', 'load_avg': round(os.getloadavg()[0], 2),
    }, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
