"""A 5,000-object frame through the installed predictor node: peak RSS and time to answer (or cut) it.

Data: real NGSIM I-80 (../shared/ngsim, the bundled 200-vehicle scene). The node (site i80,
`input_queue: all`, markers off, the default `gates.max_objects` unless `--max-objects`) first gets
`--clean` real frames, then one frame of 5,000 objects (the 200 real vehicles tiled 25 times, new
ids, each copy shifted 0.37 m), then real frames again, in lock step (each sent after the previous one
is answered). Measured in the node process: peak RSS (VmHWM of /proc/<pid>/status) before and after
the big frame, its CPU time for the big frame (utime + stime of /proc/<pid>/stat), its own
processing time (~/debug/processing_time_ms, wall) and the counters. Targets: peak RSS <= 600 MB, the
big frame answered within 1 s (CPU and node processing time), every frame answered.

    python benchmarks/bench_node_hostile.py [--objects 5000] [--max-objects N] [--clean 10]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import installed_node  # noqa: E402  (benchmarks/)

from flash_ros.data.ngsim import frames as ngsim_frames  # noqa: E402
from flash_ros.data.ngsim import read_ngsim  # noqa: E402
from flash_ros.frame import Frame  # noqa: E402
from flash_ros.ros import codec  # noqa: E402
from flash_ros.ros.node import header_stamp  # noqa: E402

INPUT = '/predictor/input/objects'
OBJECTS = '/predictor/output/objects'
PROCESSING = '/predictor/debug/processing_time_ms'
COUNTERS = '/predictor/debug/counters'
SCENE = ROOT.parent / 'shared' / 'ngsim' / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'


def big_frame(frame: Frame, n: int, stamp: float) -> Frame:
    copies = -(-n // frame.objects.size)
    big = np.tile(frame.objects, copies)[:n]
    big['id'] = np.arange(1, n + 1, dtype=np.uint32)
    big['x'] += np.repeat(np.arange(copies, dtype=np.float64) * 0.37, frame.objects.size)[:n]
    return Frame(stamp, big, frame.frame_id)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--objects', type=int, default=5000)
    ap.add_argument('--max-objects', type=int, default=0, help='gates.max_objects for the node; 0 = the default')
    ap.add_argument('--clean', type=int, default=10, help='real frames before and after the big one')
    args = ap.parse_args()

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    log_dir = Path(tempfile.mkdtemp(prefix='bench_hostile_'))
    os.environ.setdefault('ROS_LOG_DIR', str(log_dir))

    real = list(ngsim_frames(read_ngsim(SCENE, site='i80').rows))
    clean = real[:2 * args.clean]
    t_big = clean[args.clean - 1].stamp + 0.05
    frames = clean[:args.clean] + [big_frame(clean[args.clean], args.objects, t_big)] + clean[args.clean:]
    raws = [codec.encode_objects(f) for f in frames]

    params = ['site:=i80', 'input_queue:=all', 'publish_markers:=false']
    if args.max_objects:
        params.append(f'gates.max_objects:={args.max_objects}')
    proc, _, _ = installed_node.start(log_dir, params)

    import rclpy
    from flash_msgs.msg import PredictedAgents
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Float64, String

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_node_hostile')
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    answered = threading.Semaphore(0)
    last, processing, counters = [None], [], [{}]

    def on_answer(raw: bytes) -> None:
        last[0] = header_stamp(raw)
        answered.release()

    pub = node.create_publisher(PointCloud2, INPUT, qos)
    node.create_subscription(PredictedAgents, OBJECTS, on_answer, qos, raw=True)
    node.create_subscription(Float64, PROCESSING, lambda m: processing.append(m.data), qos)
    node.create_subscription(String, COUNTERS, lambda m: counters.__setitem__(0, json.loads(m.data)), latched)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    end = time.monotonic() + 30
    while pub.get_subscription_count() == 0 or node.count_publishers(OBJECTS) == 0:
        if time.monotonic() > end:
            raise SystemExit('bench: node not connected')
        time.sleep(0.02)
    time.sleep(1.0)
    load_before = os.getloadavg()
    n_answered = 0
    result: dict = {}
    try:
        for k, raw in enumerate(raws):
            is_big = k == args.clean
            if is_big:
                hwm_before = installed_node.status_mb(proc.pid, 'VmHWM')
                rss_before = installed_node.status_mb(proc.pid, 'VmRSS')
                cpu_before = installed_node.cpu_s(proc.pid)
                t0 = time.monotonic()
            pub.publish(raw)
            ok = answered.acquire(timeout=60.0) and last[0] == header_stamp(raw)
            n_answered += ok
            if is_big:
                wall = time.monotonic() - t0
                time.sleep(0.2)  # the processing-time message follows the answer
                result['big_frame'] = {
                    'objects': args.objects, 'answered': bool(ok), 'round_trip_wall_s': round(wall, 3),
                    'node_cpu_s': round(installed_node.cpu_s(proc.pid) - cpu_before, 3),
                    'node_processing_ms': round(processing[-1], 1) if processing else None,
                    'peak_rss_before_mb': round(hwm_before, 1), 'rss_before_mb': round(rss_before, 1),
                    'peak_rss_after_mb': round(installed_node.status_mb(proc.pid, 'VmHWM'), 1),
                    'rss_after_mb': round(installed_node.status_mb(proc.pid, 'VmRSS'), 1)}
        time.sleep(0.3)
    finally:
        load_after = os.getloadavg()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=20)
        executor.shutdown(timeout_sec=2)
        spinner.join(timeout=2)
        node.destroy_node()
        rclpy.try_shutdown()
    b = result['big_frame']
    c = counters[0]
    result.update({
        'data': f'real NGSIM I-80 scene ({SCENE.name}); big frame = its 200 vehicles tiled to {args.objects}',
        'max_objects': args.max_objects or 'default', 'frames_sent': len(raws), 'frames_answered': n_answered,
        'counters': {k: c.get(k) for k in ('answered', 'rows_gated', 'gate_over_capacity', 'rejected')},
        'targets': {'peak RSS <= 600 MB': b['peak_rss_after_mb'] <= 600.0,
                    'big frame within 1 s (node CPU)': b['node_cpu_s'] <= 1.0,
                    'big frame within 1 s (node processing)': (b['node_processing_ms'] or 1e9) <= 1000.0,
                    'every frame answered': n_answered == len(raws)},
        'machine': f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, no GPU, '
                   f'Python {platform.python_version()}',
        'load_avg_before_after': [round(load_before[0], 2), round(load_after[0], 2)], 'node_exit': rc,
    })
    print(json.dumps(result, indent=2))
    return 0 if all(result['targets'].values()) and rc == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
