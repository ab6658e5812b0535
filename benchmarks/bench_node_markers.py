"""Cost of the MarkerArray of one frame: flash_ros.ros.markers' CDR writer vs rosbags' serializer.

Runs the real Predictor (installed params, site i80) over bags/i80_real_scene with the first
--agents vehicles by id, then times `markers.encode_markers` on the last frames' predictions,
and, for the same messages, rosbags `serialize_cdr` of the equivalent message objects
(decoded from our bytes, so identical content; building those objects would cost extra).

    python benchmarks/bench_node_markers.py [--agents 150] [--frames 30]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import load_config  # noqa: E402
from flash_ros.frame import Frame  # noqa: E402
from flash_ros.ros import bag as bagio  # noqa: E402
from flash_ros.ros import markers  # noqa: E402
from flash_ros.ros.node import load_predictor  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'i80_real_scene')
    ap.add_argument('--site', default='i80')
    ap.add_argument('--agents', type=int, default=150)
    ap.add_argument('--frames', type=int, default=30, help='timed frames (the last ones of the bag)')
    args = ap.parse_args()

    predictor = load_predictor(load_config(ROOT / 'config' / 'predictor.yaml', overrides={'site': args.site}))
    preds = []
    frames = list(bagio.read_frames(args.bag))
    for f in frames:
        p = predictor.step(Frame(f.stamp, np.sort(f.objects, order='id')[:args.agents], f.frame_id))
        preds.append(p)
    preds = preds[-args.frames:]
    ours, theirs, sizes, counts = [], [], [], []
    for p in preds:
        t0 = time.perf_counter()
        raw = markers.encode_markers(p)
        ours.append((time.perf_counter() - t0) * 1e3)
        msg = markers.decode_markers(raw)
        t0 = time.perf_counter()
        again = markers.reserialize(msg)
        theirs.append((time.perf_counter() - t0) * 1e3)
        assert again == raw
        sizes.append(len(raw))
        counts.append(len(msg.markers))
    print(json.dumps({
        'data': f'real NGSIM {args.bag.name}, first {args.agents} vehicles by id, last {len(preds)} frames',
        'markers_per_message': int(np.median(counts)), 'bytes_per_message': int(np.median(sizes)),
        'flash_ros_writer_ms': {'median': float(np.median(ours)), 'p90': float(np.percentile(ours, 90))},
        'rosbags_serialize_only_ms': {'median': float(np.median(theirs)), 'p90': float(np.percentile(theirs, 90))},
        'machine': f'{os.cpu_count()} cores, no GPU', 'load_avg': round(os.getloadavg()[0], 2),
    }, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
