"""The output hop alone: a prediction-table-sized message from one process to a Python subscriber in another.

bench_node_latency's output hop (publish to the planner's callback) is 3-4.5 ms for a 150-agent table.
This probe takes the predictor out: the sender publishes serialized PointCloud2 messages of the table's
size at 10 Hz with the node's own settings (its Fast DDS profile and `keep_heap`, flash_ros.ros.node),
and a receiver process (raw subscription, rclpy's executor, as the benchmark's planner) records when
each arrives and how many minor page faults its process took per message, with glibc's malloc defaults
or with the heap kept (`keep_heap`). Sender pinned to the last core, receiver to the first.

    python benchmarks/bench_node_hop.py [--size-mb 1.36] [--vary 0.04 0] [--messages 150]

Prints, per receiver malloc and size spread: hop median / p90 (publish call to callback, machine-wide
monotonic clock), the receiver's page faults per message and the publish call's duration.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import fault_counter  # noqa: E402  (benchmarks/: imports nothing of flash_ros)

TOPIC = '/bench_node_hop'
QOS_DEPTH = 100
CORES = sorted(os.sched_getaffinity(0))


def _receiver(n: int, keep: bool) -> int:
    """Take n messages; JSON lines of (stamp ns, arrival ns, faults since the previous message) to stdout.

    A bare rclpy process: it imports no flash_ros (what a process imported first moves where its large blocks
    land, so whether it faults: this one, importing flash_ros.ros.codec first, took 0-3 faults per message).
    """
    if keep:
        from flash_ros.ros.node import keep_heap
        print(f'receiver: {keep_heap()}', file=sys.stderr)
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    rclpy.init()
    node = rclpy.create_node('bench_node_hop_receiver')
    got: list[tuple[int, int, int]] = []
    faults = fault_counter()

    def on_message(raw: bytes) -> None:
        t = time.monotonic_ns()
        sec, nsec = struct.unpack_from('<iI', raw, 4)  # little-endian CDR: the header stamp after 4 bytes
        got.append((sec * 1_000_000_000 + nsec, t, faults()))

    qos = QoSProfile(depth=QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(PointCloud2, TOPIC, on_message, qos, raw=True)
    print('ready', flush=True)
    end = time.monotonic() + 60 + n * 0.2
    while len(got) < n and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.2)
    print(json.dumps(got), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _messages(n: int, size: int, vary: float, seed: int = 0) -> Iterator:
    """n PointCloud2 tables of 53-byte rows (the prediction table's), sizes uniform in size * (1 +- vary), made one
    at a time (between two publishes, in the sender's idle 0.1 s)."""
    from sensor_msgs.msg import PointCloud2

    rng = random.Random(seed)
    for _ in range(n):
        msg = PointCloud2(height=1, point_step=53, is_dense=True)
        msg.width = int(size * (1.0 + vary * (2.0 * rng.random() - 1.0))) // 53
        msg.row_step = 53 * msg.width
        msg.data = bytes(msg.row_step)
        yield msg


def _run(n: int, size: int, vary: float, keep_receiver: bool) -> dict:
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2

    from flash_ros.ros.node import fastdds_profile, fastdds_profile_done

    receiver = subprocess.Popen([sys.executable, __file__, '--receiver', str(n), str(int(keep_receiver))],
                                stdout=subprocess.PIPE, text=True,
                                preexec_fn=(lambda: os.sched_setaffinity(0, {CORES[0]})) if len(CORES) > 1 else None)
    assert receiver.stdout.readline().strip() == 'ready'
    dds = fastdds_profile()  # as the node starts (the receiver, started before, keeps Fast DDS' defaults)
    rclpy.init()
    node = rclpy.create_node('bench_node_hop_sender')
    fastdds_profile_done()
    pub = node.create_publisher(PointCloud2, TOPIC, QoSProfile(depth=QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE))
    end = time.monotonic() + 30
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(1.0)
    publish_ms = []
    for msg in _messages(n, size, vary):
        t = time.monotonic_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        data = serialize_message(msg)
        t0 = time.perf_counter()
        pub.publish(data)
        publish_ms.append((time.perf_counter() - t0) * 1e3)
        time.sleep(0.1)
    got = json.loads(receiver.stdout.readline() or '[]')
    receiver.wait(timeout=30)
    node.destroy_node()
    rclpy.shutdown()
    skip = min(20, n // 5)  # discovery and the first messages' one-off costs
    hop = np.array([(t - s) * 1e-6 for s, t, _ in got[skip:]])
    faults = np.array([f for _, _, f in got[skip:]])
    return {'size_mb': size / 1e6, 'vary': vary, 'receiver_heap_kept': keep_receiver, 'received': len(got), 'sent': n,
            'hop_median_ms': float(np.median(hop)), 'hop_p90_ms': float(np.percentile(hop, 90)),
            'receiver_faults_per_message': float(np.median(faults)),
            'publish_median_ms': float(np.median(publish_ms[skip:])), 'sender_dds': dds}


def main() -> int:
    if sys.argv[1:2] == ['--receiver']:
        return _receiver(int(sys.argv[2]), sys.argv[3] == '1')
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--size-mb', type=float, default=1.36, help='message size [MB] (a 150-agent table: 1.36)')
    ap.add_argument('--vary', type=float, nargs='+', default=[0.04, 0.0],
                    help='relative size spread(s) (the node\'s tables: about 0.04)')
    ap.add_argument('--messages', type=int, default=150)
    args = ap.parse_args()
    if len(CORES) > 1:
        os.sched_setaffinity(0, {CORES[-1]})
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random().randrange(120, 230)))
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='bench_node_hop-'))
    from flash_ros.ros.node import keep_heap

    print(f'sender (as the node): {keep_heap()}; {len(CORES)} cores, load {os.getloadavg()[0]:.2f}', flush=True)
    print(f'sender DDS: {_run(10, 1000, 0.0, False)["sender_dds"]} (a 10-message warm-up)', flush=True)
    print('| receiver malloc | size spread | received | hop median / p90 [ms] | receiver faults per message | '
          'publish [ms] |\n|---|---|---|---|---|---|', flush=True)
    for keep in (False, True):
        for vary in args.vary:
            r = _run(args.messages, int(args.size_mb * 1e6), vary, keep)
            if r['received'] < r['sent']:
                print(f"lost {r['sent'] - r['received']} messages", file=sys.stderr)
            print(f"| {'heap kept' if keep else 'glibc defaults'} | +-{vary:.0%} | {r['received']} / {r['sent']} | "
                  f"{r['hop_median_ms']:.2f} / {r['hop_p90_ms']:.2f} | {r['receiver_faults_per_message']:.0f} | "
                  f"{r['publish_median_ms']:.2f} |", flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
