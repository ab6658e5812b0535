"""`make demo`: replay a minute of real NGSIM through the installed predictor node, record, evaluate.

The default input is the densest minute (`--seconds`) of the real US-101 subset's test vehicles
with their leaders reconstructed from Space_Headway (bags/us101_real_test_leaders): real traffic,
each vehicle with the one neighbour the file records, so the comparison with constant velocity
(the wire's last-frame velocity, the textbook CV) is a meaningful one. That minute is cut into
out/demo/input, a bag of its own (the same messages), so that the printed command reproduces it.

The demo runs on a DDS domain of its own (`flash_ros.ros.domain.isolate`: a ROS_DOMAIN_ID no other
flash_ros run holds, discovery on localhost only, logs in a temporary folder); two demos at once
never answer each other's frames.

Steps (each prints what it does):
1. start the INSTALLED `predictor` executable (install/lib/flash_ros/predictor, found through
   `ament_index_python.get_package_prefix('flash_ros')`) with the bag's site;
2. subscribe to its `~/output/predictions` and keep every message (raw CDR);
3. play the bag into `~/input/objects` with the data engineer's `replay` tool, which waits for
   the node's subscription and for every message to be acknowledged;
4. wait for one prediction per frame, stop the node (SIGINT to its pid), write the predictions
   into a bag (out/demo/predictions);
5. print the evaluation of those recorded predictions (`evaluate BAG --predictions ... --mode
   stream`; CV and DA are run offline on the same windows) and write its pictures (RMSE against
   horizon, the close-ups of a lane changer and of one agent of each kind, the lane change's
   posterior over time) into out/demo.

When the node cannot be run (not installed, not built yet), the demo says so and falls
back to `evaluate BAG --run` so that it still shows the numbers of the shared core.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NODE = 'predictor'
INPUT = f'/{NODE}/input/objects'
OUTPUT = f'/{NODE}/output/predictions'


#: The demo bag (bags/README.md): real US-101 test vehicles with their reconstructed leaders.
DEMO_BAG = 'us101_real_test_leaders'


def densest(bag: Path, seconds: float) -> tuple[int, int]:
    """(first, last) log time [ns] of the `seconds` of /objects with the most real vehicles (leaders not counted)."""
    import numpy as np

    from flash_ros.data.leaders import is_leader
    from flash_ros.ros import codec
    from flash_ros.ros.bag import OBJECTS_TOPIC, read_raw
    stamps, counts = [], []
    for m in read_raw(bag, [OBJECTS_TOPIC]):
        stamps.append(m.timestamp)
        counts.append(int((~is_leader(codec.decode_objects(m.data).objects['id'])).sum()))
    n = max(1, min(len(stamps), int(round(seconds * 10))))
    total = np.convolve(np.asarray(counts, float), np.ones(n), 'valid')
    i = int(np.argmax(total))
    return stamps[i], stamps[i + n - 1]


def cut_bag(bag: Path, out: Path, t0: int, t1: int) -> int:
    """Copy the /objects messages logged in [t0, t1] ns, and the latched topics, into a new bag; returns the frames."""
    import json

    from flash_ros.ros import codec
    from flash_ros.ros.bag import METADATA_TOPIC, OBJECTS_TOPIC, BagWriter, read_raw
    n = 0
    with BagWriter(out, overwrite=True) as w:
        for m in read_raw(bag):
            if m.topic == OBJECTS_TOPIC and not t0 <= m.timestamp <= t1:
                continue
            if m.topic not in w.counts:
                w.add_topic(m.topic, m.msgtype, latched=m.latched)
            data = m.data
            if m.topic == METADATA_TOPIC:
                meta = json.loads(codec.decode_string(data))
                meta['segment'] = {'of': str(bag), 'first_ns': t0, 'last_ns': t1}
                data = codec.encode_string(json.dumps(meta))
            w.write(m.topic, max(m.timestamp, t0) if m.latched else m.timestamp, data)
            n += m.topic == OBJECTS_TOPIC
    return n


def bundled_bag() -> Path:
    """The bundled demo bag (bags/DEMO_BAG)."""
    bag = ROOT / 'bags' / DEMO_BAG
    if not (bag / 'metadata.yaml').exists():
        raise SystemExit(f'demo: {bag} is missing (make bags)')
    return bag


def installed(tool: str) -> Path | None:
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError:
        return None
    try:
        exe = Path(get_package_prefix('flash_ros')) / 'lib' / 'flash_ros' / tool
    except PackageNotFoundError:
        return None
    return exe if exe.exists() else None


class Recorder:
    """An rclpy subscriber that keeps every raw prediction message, spun in a thread."""

    def __init__(self, topic: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node('flash_demo_recorder')
        self.messages: list[bytes] = []
        self.lock = threading.Lock()
        qos = QoSProfile(depth=1000, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = self.node.create_subscription(PointCloud2, topic, self._on, qos, raw=True)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on(self, data: bytes) -> None:
        with self.lock:
            self.messages.append(bytes(data))

    def count(self) -> int:
        with self.lock:
            return len(self.messages)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()
        self.thread.join(timeout=2.0)


def write_predictions(messages: list[bytes], out: Path, topic: str = '/predictions') -> None:
    from flash_ros.ros import codec
    from flash_ros.ros.bag import BagWriter
    with BagWriter(out, overwrite=True) as bag:
        bag.add_topic(topic, codec.POINTCLOUD2)
        for data in messages:
            pred = codec.decode_predictions(data)
            bag.write(topic, codec.stamp_to_ns(pred.stamp), data)


def run_node_demo(bag: Path, site: str, n_frames: int, out: Path, rate: float) -> Path | None:
    """Steps 1-4; returns the predictions bag, or None if the node cannot be run."""
    exe = installed('predictor')
    if exe is None:
        print('demo: the predictor node is not installed (install/lib/flash_ros/predictor); '
              'falling back to evaluate --run', flush=True)
        return None
    replay = installed('replay')
    replay_cmd = [str(replay)] if replay else [sys.executable, '-m', 'flash_ros.cli.replay']
    print(f'demo: starting {exe} (site {site})', flush=True)
    node = subprocess.Popen([str(exe), '--ros-args', '-p', f'site:={site}', '-p', 'publish_markers:=false',
                             '-p', 'input_queue:=all'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log_lines: list[str] = []
    threading.Thread(target=lambda: log_lines.extend(iter(node.stdout.readline, '')), daemon=True).start()
    rec = Recorder(OUTPUT)
    try:
        deadline = time.time() + 60
        while not any('ready' in line for line in log_lines) and node.poll() is None and time.time() < deadline:
            time.sleep(0.1)
        if node.poll() is not None or not any('ready' in line for line in log_lines):
            time.sleep(0.5)
            print(''.join(log_lines[-30:]), file=sys.stderr)
            raise SystemExit(f'demo: the predictor did not start (status {node.poll()})')
        cmd = replay_cmd + [str(bag), '--topic-remap', f'/objects:={INPUT}', '--wait-for-subscribers', '1',
                            '--wait-timeout', '60', '--rate', str(rate)]
        print(f'demo: {" ".join(cmd)}', flush=True)
        t0 = time.time()
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if r.returncode != 0:
            print(r.stdout[-2000:], file=sys.stderr)
            print(''.join(log_lines[-30:]), file=sys.stderr)
            raise SystemExit(f'demo: replay failed with status {r.returncode}')
        deadline = time.time() + 60
        while rec.count() < n_frames and time.time() < deadline and node.poll() is None:
            time.sleep(0.1)
        print(f'demo: replayed {n_frames} frames in {time.time() - t0:.1f} s, recorded {rec.count()} predictions',
              flush=True)
        if node.poll() is not None:
            print(''.join(log_lines[-30:]), file=sys.stderr)
            raise SystemExit(f'demo: the predictor exited with status {node.returncode}')
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGINT)
            try:
                node.wait(timeout=10)
            except subprocess.TimeoutExpired:
                node.kill()
        rec.close()
    if rec.count() < n_frames:
        print(f'demo: warning: {n_frames - rec.count()} frames got no prediction', file=sys.stderr)
    pred_bag = out / 'predictions'
    write_predictions(rec.messages, pred_bag)
    print(f'demo: wrote {pred_bag}', flush=True)
    return pred_bag


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='demo', description=__doc__.split('\n\n')[0])
    ap.add_argument('--bag', type=Path, default=None, help=f'bag to replay (default: bags/{DEMO_BAG})')
    ap.add_argument('--out', type=Path, default=ROOT / 'out' / 'demo')
    ap.add_argument('--rate', type=float, default=4.0, help='replay rate (default 4)')
    ap.add_argument('--seconds', type=float, default=60.0,
                    help='replay the densest SECONDS of the bag (default 60; 0 = all of it)')
    args = ap.parse_args(argv)
    if args.rate <= 0 or args.seconds < 0:
        ap.error(f'--rate must be > 0 and --seconds >= 0 (got {args.rate}, {args.seconds})')
    from flash_ros.ros.domain import isolate
    domain = isolate()  # before rclpy starts: the node, replay and the recorder share a domain no other run uses
    print(f'demo: DDS domain {domain} (ROS_DOMAIN_ID), localhost only', flush=True)
    from flash_ros.cli import evaluate
    from flash_ros.ros.bag import read_metadata, topics
    bag = source = args.bag or bundled_bag()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.seconds:
        t0, t1 = densest(bag, args.seconds)
        bag = args.out / f'{source.name}_densest_{args.seconds:g}s'
        n = cut_bag(source, bag, t0, t1)
        print(f'demo: the densest {n / 10:.0f} s of {source} ({(t1 - t0) / 1e9:.1f} s from log time '
              f'{t0 / 1e9:.1f}) -> {bag}', flush=True)
    meta = read_metadata(bag)
    n_frames = topics(bag)['/objects'][1]
    print(f'demo: bag {bag} ({meta.get("site")}, {meta.get("data") or "see metadata"}, {n_frames} frames)', flush=True)
    pred = run_node_demo(bag, meta['site'], n_frames, args.out, args.rate)
    # --jobs 1: this process has run rclpy (DDS threads); forking workers after that can deadlock
    title = f'Demo: {source.name}' + (f', its densest {n_frames / 10:.0f} s' if args.seconds else '')
    common = [str(bag), '--split', 'all', '--jobs', '1', '--json', str(args.out / 'report.json'), '--markdown',
              str(args.out / 'report.md'), '--plots', str(args.out), '--title', title]
    if pred is not None:
        cmd = common + ['--predictions', str(pred), '--mode', 'stream', '--quiet']
    else:
        cmd = common + ['--run', '--mode', 'stream', '--quiet']
    print('demo: evaluate ' + ' '.join(cmd), flush=True)
    status = evaluate.main(cmd)
    if status == 0:
        import json

        from flash_ros.evaluation.report import console, metric_table
        doc = json.loads((args.out / 'report.json').read_text())
        print()
        print(console(doc))
        print()
        print('\n'.join(metric_table(doc['methods'], 'rmse', counts=True)))
        pictures = [args.out / f'eval_{k}.png' for k in ('rmse', 'closeup', 'agents', 'posterior')]
        print(f'\nreproduce the table from the recording: {doc["command"]}')
        if pred is not None:
            print(f'or offline, the same core on the same frames: evaluate {bag} --run --mode stream --split all')
        print(f'full report: {args.out / "report.md"}')
        print('pictures: ' + ', '.join(str(p) for p in pictures if p.exists()))
    return status


if __name__ == '__main__':
    os.environ.setdefault('PYTHONUNBUFFERED', '1')
    sys.exit(main())
