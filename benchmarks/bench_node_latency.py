"""End-to-end latency of the installed predictor node: publish an object table -> its predictions received.

Starts `lib/flash_ros/predictor` (found through the ament index, as `ros2 run` would; run
`source install/setup.sh` first, or `make bench`) with the installed params file, then
publishes real NGSIM frames (bags/i80_real_scene, the first --agents vehicles by id of every
frame) at --rate Hz over DDS from this process, and records when each prediction message
arrives (matched by header stamp). Latency = arrival - publish, both on this process's
monotonic clock, so it includes decode, Predictor.step, encode, two DDS hops of the tables
and the probe's executor. Passes are separated by a time gap > max_gap (the predictor resets).

    python benchmarks/bench_node_latency.py [--agents 150] [--rate 10] [--passes 3] [--markers]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros import bag as bagio  # noqa: E402
from flash_ros import codec  # noqa: E402
from flash_ros.frame import Frame  # noqa: E402
from flash_ros.node import header_stamp  # noqa: E402

INPUT = '/predictor/input/objects'
PREDICTIONS = '/predictor/output/predictions'
MARKERS = '/predictor/output/markers'
PROCESSING = '/predictor/debug/processing_time_ms'


def _frames(bag: Path, agents: int, passes: int, gap: float) -> list[bytes]:
    frames = list(bagio.read_frames(bag))
    duration = frames[-1].stamp - frames[0].stamp
    out = []
    for p in range(passes):
        shift = p * (duration + gap)
        for f in frames:
            objs = np.sort(f.objects, order='id')[:agents]
            out.append(codec.encode_objects(Frame(f.stamp + shift, objs, f.frame_id)))
    return out


def _start_node(log_dir: Path, site: str, qos_depth: int, method: str) -> tuple[subprocess.Popen, Path]:
    from ament_index_python.packages import get_package_prefix

    prefix = Path(get_package_prefix('flash_ros'))
    exe = prefix / 'lib' / 'flash_ros' / 'predictor'
    params = prefix / 'share' / 'flash_ros' / 'config' / 'predictor.yaml'
    log = log_dir / 'predictor.log'
    cmd = [str(exe), '--ros-args', '--params-file', str(params), '-p', f'site:={site}',
           '-p', f'qos_depth:={qos_depth}', '-p', f'method:={method}']
    proc = subprocess.Popen(cmd, stdout=open(log, 'wb'), stderr=subprocess.STDOUT)
    end = time.monotonic() + 120
    while 'ready:' not in log.read_text(errors='replace'):
        if proc.poll() is not None or time.monotonic() > end:
            raise SystemExit(f'predictor did not start:\n{log.read_text(errors="replace")}')
        time.sleep(0.05)
    return proc, log


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--bag', type=Path, default=ROOT / 'bags' / 'i80_real_scene')
    ap.add_argument('--site', default='i80')
    ap.add_argument('--agents', type=int, default=150)
    ap.add_argument('--rate', type=float, default=10.0)
    ap.add_argument('--passes', type=int, default=3)
    ap.add_argument('--warmup', type=int, default=10, help='first frames not counted')
    ap.add_argument('--markers', action='store_true', help='also subscribe the MarkerArray (the node then builds it)')
    ap.add_argument('--qos-depth', type=int, default=100)
    ap.add_argument('--method', default='flash', help='flash, or cv to measure the node and DDS without the model')
    args = ap.parse_args()

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    log_dir = Path(tempfile.mkdtemp(prefix='bench_node_'))
    os.environ.setdefault('ROS_LOG_DIR', str(log_dir))
    messages = _frames(args.bag, args.agents, args.passes, gap=5.0)
    n_agents = [codec.decode_objects(m).objects.size for m in messages[:5]]

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Float64
    from visualization_msgs.msg import MarkerArray

    proc, log = _start_node(log_dir, args.site, args.qos_depth, args.method)
    load_before = os.getloadavg()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_node_latency')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    sent: dict[tuple[int, int], float] = {}
    received: dict[tuple[int, int], float] = {}
    processing: list[float] = []
    n_markers = [0]
    lock = threading.Lock()

    def on_pred(raw: bytes) -> None:
        t = time.monotonic()
        with lock:
            received[header_stamp(raw)] = t

    def on_markers(raw: bytes) -> None:
        n_markers[0] += 1

    pub = node.create_publisher(PointCloud2, INPUT, qos)
    node.create_subscription(PointCloud2, PREDICTIONS, on_pred, qos, raw=True)
    node.create_subscription(Float64, PROCESSING, lambda m: processing.append(m.data), qos)
    if args.markers:
        node.create_subscription(MarkerArray, MARKERS, on_markers, qos, raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        end = time.monotonic() + 30
        while pub.get_subscription_count() == 0 or node.count_publishers(PREDICTIONS) == 0:
            if time.monotonic() > end:
                raise SystemExit('bench: node not connected')
            time.sleep(0.02)
        time.sleep(1.0)
        stamps = [header_stamp(m) for m in messages]
        t0 = time.monotonic() + 0.2
        for k, raw in enumerate(messages):
            due = t0 + k / args.rate
            while (delay := due - time.monotonic()) > 0:
                time.sleep(delay)
            sent[stamps[k]] = time.monotonic()
            pub.publish(raw)
        end = time.monotonic() + 60
        while len(received) < len(messages) and time.monotonic() < end:
            time.sleep(0.05)
    finally:
        load_after = os.getloadavg()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10)
        executor.shutdown(timeout_sec=2)
        node.destroy_node()
        rclpy.try_shutdown()

    counted = stamps[args.warmup:]
    lat = np.array([(received[s] - sent[s]) * 1e3 for s in counted if s in received])
    proc_ms = np.array(processing[args.warmup:])
    result = {
        'data': f'real NGSIM, {args.bag.name}, first {args.agents} vehicles by id per frame ({n_agents[0]} sent)',
        'method': args.method, 'rate_hz': args.rate, 'frames_sent': len(messages), 'frames_counted': len(counted),
        'answered': len(received), 'lost': len(counted) - lat.size, 'markers_subscribed': args.markers,
        'markers_received': n_markers[0],
        'latency_ms': {'median': float(np.median(lat)), 'p90': float(np.percentile(lat, 90)),
                       'p99': float(np.percentile(lat, 99)), 'max': float(lat.max())},
        'node_processing_ms': {'median': float(np.median(proc_ms)), 'p99': float(np.percentile(proc_ms, 99))},
        'machine': f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, no GPU',
        'load_avg_before_after': [round(load_before[0], 2), round(load_after[0], 2)],
        'node_exit': rc,
    }
    print(json.dumps(result, indent=2))
    return 0 if result['lost'] == 0 and rc == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
