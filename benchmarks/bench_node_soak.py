"""Soak test of the installed predictor node: 20 minutes of 150-agent traffic, as fast as it answers.

Data: the simulated replica (SUMO on the US-101 layout, `make replica`): the whole 15-minute file
0750am-0805am, then the first 5 minutes of 0805am-0820am shifted to follow it (ids + 100000), the
first 150 vehicles by id of every frame: 12,000 frames at 10 Hz of stamps. The probe sends a frame
as soon as the previous one is answered (lock step, so nothing is dropped by any queue) and
samples the node's resident memory (VmRSS of /proc/<pid>/status) every 600 frames (1 min of
traffic). Targets: RSS after the warm-up (the first 2 min) grows by <= 50 MB to the end, and every
frame is answered.

    python benchmarks/bench_node_soak.py [--minutes 20] [--agents 150] [--warmup-minutes 2]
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
from collections.abc import Iterator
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
FILES = ('trajectories-0750am-0805am.txt.gz', 'trajectories-0805am-0820am.txt.gz')


def traffic(replica: Path, minutes: float, agents: int) -> Iterator[bytes]:
    """CDR object tables of `minutes` of replica traffic, files chained in time (see the module doc)."""
    left = int(round(minutes * 600))
    t_next = None
    for k, name in enumerate(FILES):
        rows = read_ngsim(replica / name, site='us101').rows
        fr = list(ngsim_frames(rows))
        del rows
        shift = 0.0 if t_next is None else t_next - fr[0].stamp
        for f in fr:
            objs = np.sort(f.objects, order='id')[:agents].copy()
            objs['id'] += np.uint32(100000 * k)
            yield codec.encode_objects(Frame(f.stamp + shift, objs, f.frame_id))
            left -= 1
            if left == 0:
                return
        t_next = fr[-1].stamp + shift + 0.1
    raise SystemExit(f'only {int(round(minutes * 600)) - left} frames of traffic in {replica}')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--replica', type=Path, default=ROOT / 'data' / 'replica')
    ap.add_argument('--minutes', type=float, default=20.0)
    ap.add_argument('--agents', type=int, default=150)
    ap.add_argument('--warmup-minutes', type=float, default=2.0)
    ap.add_argument('--timeout', type=float, default=30.0, help='s to wait for one answer')
    args = ap.parse_args()

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    log_dir = Path(tempfile.mkdtemp(prefix='bench_soak_'))
    os.environ.setdefault('ROS_LOG_DIR', str(log_dir))
    proc, _, _ = installed_node.start(log_dir, ['site:=us101', 'input_queue:=all', 'publish_markers:=false'])

    import rclpy
    from flash_msgs.msg import PredictedAgents
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import PointCloud2

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_node_soak')
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    answered = threading.Semaphore(0)
    last = [None]

    def on_answer(raw: bytes) -> None:
        last[0] = header_stamp(raw)
        answered.release()

    pub = node.create_publisher(PointCloud2, INPUT, qos)
    node.create_subscription(PredictedAgents, OBJECTS, on_answer, qos, raw=True)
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
    samples: list[tuple[int, float, float]] = [(0, 0.0, installed_node.status_mb(proc.pid))]  # (frame, wall s, RSS MB)
    sent = n_answered = 0
    lost = []
    t0 = time.monotonic()
    try:
        for raw in traffic(args.replica, args.minutes, args.agents):
            pub.publish(raw)
            sent += 1
            if answered.acquire(timeout=args.timeout) and last[0] == header_stamp(raw):
                n_answered += 1
            else:
                lost.append(sent)
            if sent % 600 == 0:
                samples.append((sent, time.monotonic() - t0, installed_node.status_mb(proc.pid)))
    finally:
        wall = time.monotonic() - t0
        load_after = os.getloadavg()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=20)
        executor.shutdown(timeout_sec=2)
        spinner.join(timeout=2)  # before the interpreter exits (else the C++ side may abort at exit)
        node.destroy_node()
        rclpy.try_shutdown()
    warm = int(round(args.warmup_minutes * 600))
    after = [s for s in samples if s[0] >= warm]
    growth = after[-1][2] - after[0][2] if after else float('nan')
    result = {
        'data': f'simulated replica (US-101 layout), {args.minutes:g} min of traffic, first {args.agents} vehicles '
                'by id per frame',
        'frames_sent': sent, 'frames_answered': n_answered, 'lost': lost[:20],
        'wall_s': round(wall, 1), 'frames_per_s': round(sent / wall, 1),
        'rss_mb': [[f, round(t, 1), round(m, 1)] for f, t, m in samples],
        'rss_after_warmup_mb': round(after[0][2], 1) if after else None,
        'rss_end_mb': round(samples[-1][2], 1), 'rss_growth_after_warmup_mb': round(growth, 1),
        'targets': {'rss growth <= 50 MB': growth <= 50.0, 'every frame answered': n_answered == sent},
        'machine': f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, no GPU',
        'load_avg_before_after': [round(load_before[0], 2), round(load_after[0], 2)], 'node_exit': rc,
    }
    print(json.dumps(result, indent=2))
    return 0 if all(result['targets'].values()) and rc == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
