"""End-to-end latency of the installed predictor node: publish an object table -> its predictions received.

Two paths side by side, each in its own node runs on the same frames: `table` (the node publishes
only the PointCloud2 prediction table, ~/output/predictions) and `typed` (only the
flash_msgs/PredictedAgents on ~/output/objects), in the order table, typed, typed, table (pooled
per path). Targets: typed median <= 25 ms, and within 3 ms of the table path's median. A third,
`autoware` (`--paths autoware`), is an Autoware stack's: the same frames sent as
autoware_perception_msgs/TrackedObjects (input_type autoware), PredictedObjects received.

Starts `lib/flash_ros/predictor` (found through the ament index, as `ros2 run` would; run
`source install/setup.sh` first, or `make bench`) with the installed params file, then
publishes real NGSIM frames (bags/i80_real_scene, the first --agents vehicles by id of every
frame) at --rate Hz over DDS from this process (the tracker's part), while a second process
of this script, the receiver (the planner's part), records when each prediction message
arrives (matched by header stamp). Latency = arrival - publish on the machine-wide monotonic
clock, so it includes decode, Predictor.step, encode, two DDS hops of the tables and the
receiver's executor. Passes are separated by a time gap > max_gap (the predictor resets). The node
runs with its shipped input_queue (latest, as live): frames it drops behind a slow one are reported
(`dropped_by_node`); a frame neither answered nor dropped is lost, and fails the run.

Sender and receiver are two processes, as the tracker and the planner of a stack are. The node
runs pinned to the last core, the sender and the receiver to the others (`--no-pin`: wherever
the kernel puts them; then the receiver's DDS thread often wakes on the node's core in the
middle of its publish: publish 4.2-5.1 ms wall for 0.9-1.1 ms CPU, measured). The receiver's
malloc is glibc's default unless --probe-keep-heap: prediction messages of varying size
(1.2-1.4 MB) then often land in freshly mapped pages, which is most of the output hop.

    python benchmarks/bench_node_latency.py [--agents 150] [--rate 10] [--passes 3] [--markers] [--breakdown]
        [--param publish_modes:=most_likely] [--probe-keep-heap] [--no-pin]

--breakdown runs the same node code (flash_ros.ros.node.main, from the install) through a wrapper in
this file that times each stage of the frame (wall and main-thread CPU time) and records, on
the machine-wide monotonic clock, when each frame reached the node's callback, when the main
thread took it, and when its prediction was published; the probe's send and receive times then
split the latency into input hop, queue hand-over, decode, step, encode, publish and output hop.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if sys.argv[1:2] != ['--timed-node']:  # the timed node imports flash_ros from the install, as the node does
    sys.path.insert(0, str(ROOT))

import installed_node  # noqa: E402  (benchmarks/)
from machine import fault_counter, speed_probe  # noqa: E402  (benchmarks/)

from flash_ros.frame import Frame  # noqa: E402
from flash_ros.ros import bag as bagio  # noqa: E402
from flash_ros.ros import codec  # noqa: E402
from flash_ros.ros.node import header_stamp  # noqa: E402

INPUT = '/predictor/input/objects'
PREDICTIONS = '/predictor/output/predictions'
MARKERS = '/predictor/output/markers'
PROCESSING = '/predictor/debug/processing_time_ms'
OBJECTS = '/predictor/output/objects'
#: Node parameters and the topic the probe times, per path.
#: The cores this process may run on at its start (each node run re-pins from these).
CORES = sorted(os.sched_getaffinity(0))
AUTOWARE_OUT = '/predictor/output/predicted_objects'
PATHS = {'table': (('publish_objects:=false',), PREDICTIONS), 'typed': (('publish_table:=false',), OBJECTS),
         # an Autoware stack: TrackedObjects in (input_type autoware), PredictedObjects out
         'autoware': (('input_type:=autoware', 'publish_objects:=false', 'publish_table:=false'), AUTOWARE_OUT)}


def _as_tracked(messages: list[bytes]) -> list[bytes]:
    """The same frames as autoware_perception_msgs/TrackedObjects (the `autoware` path's input)."""
    from flash_ros.ros import autoware

    return [autoware.encode_tracked_objects(codec.decode_objects(m)) for m in messages]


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


# --------------------------------------------------------------------------- --breakdown: the timed node

TIMERS_ENV = 'FLASH_BENCH_TIMERS'
STAGES = ('decode', 'predict', 'encode', 'publish', 'commit')


def _timed_node() -> int:
    """flash_ros.ros.node.main with timers around the stages of PredictorNode.process; JSON to $FLASH_BENCH_TIMERS."""
    import atexit

    import flash_ros.ros.node as node_mod

    stages: dict[str, list[tuple[float, float]]] = {name: [] for name in STAGES + ('process',)}
    events: list[tuple[str, list[int], float]] = []  # (what, stamp, time.monotonic())

    in_frame = False  # inside `process`: the start-up's warm_io calls the same stages and is not recorded

    def timed(fn, name):
        def call(*args, **kwargs):
            w0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                if in_frame:
                    stages[name].append(((time.perf_counter() - w0) * 1e3, (time.thread_time() - c0) * 1e3))
        return call

    init, on_objects, process = (node_mod.PredictorNode.__init__, node_mod.PredictorNode._on_objects,
                                 node_mod.PredictorNode.process)

    def new_init(self, node, predictor, cfg, params):
        predictor.predict = timed(predictor.predict, 'predict')  # the node's step: predict, publish, commit
        commit, timed_commit = predictor.commit, timed(predictor.commit, 'commit')
        # the node's commit after publishing (predict's own first call finds nothing pending)
        predictor.commit = lambda: timed_commit() if predictor._pending is not None else commit()
        init(self, node, predictor, cfg, params)
        self.codec.decode_objects = timed(self.codec.decode_objects, 'decode')  # the node process's module
        self.codec.encode_predictions = timed(self.codec.encode_predictions, 'encode')
        self.typed.encode_predicted_agents = timed(self.typed.encode_predicted_agents, 'encode')
        self.autoware.decode_tracked = timed(self.autoware.decode_tracked, 'decode')
        self.autoware.encode_predicted_objects = timed(self.autoware.encode_predicted_objects, 'encode')
        for pub in (self.pub_predictions, self.pub_objects, self.pub_autoware):
            if pub is None:
                continue
            publish = timed(pub.publish, 'publish')

            def publish_and_mark(raw, publish=publish):
                publish(raw)
                events.append(('published', list(header_stamp(raw)), time.monotonic()))
            pub.publish = publish_and_mark

    def new_on_objects(self, raw):
        events.append(('callback', list(header_stamp(raw)), time.monotonic()))
        on_objects(self, raw)

    def new_process(self, raw):
        nonlocal in_frame
        events.append(('taken', list(header_stamp(raw)), time.monotonic()))
        in_frame = True
        try:
            return timed(process, 'process')(self, raw)
        finally:
            in_frame = False

    node_mod.PredictorNode.__init__ = new_init
    node_mod.PredictorNode._on_objects = new_on_objects
    node_mod.PredictorNode.process = new_process

    def dump() -> None:
        with open(os.environ[TIMERS_ENV], 'w') as fh:
            json.dump({'stages': stages, 'events': events}, fh)
    atexit.register(dump)
    return node_mod.main(['predictor'] + sys.argv[2:])


# --------------------------------------------------------------------------- the receiver process

def _receiver(topic_kind: str, out: str, markers: bool, keep: bool) -> int:
    """Subscribe the node's outputs until SIGINT; JSON of arrival times (machine-wide monotonic) to `out`."""
    if keep:
        from flash_ros.ros.node import keep_heap
        print(f'receiver: {keep_heap()}', file=sys.stderr)
    import rclpy
    from flash_msgs.msg import PredictedAgents
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import Float64
    from visualization_msgs.msg import MarkerArray

    rclpy.init()  # rclpy's own SIGINT handler: it shuts the context down, and spin returns
    node = rclpy.create_node(f'bench_node_latency_receiver_{topic_kind}')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    received: list[tuple[list[int], float]] = []
    processing: list[float] = []
    n_markers = [0]

    faults: list[int] = []  # minor page faults of this process since the previous prediction message
    faults_since_last = fault_counter()

    def on_pred(raw: bytes) -> None:
        received.append((list(header_stamp(raw)), time.monotonic()))
        faults.append(faults_since_last())

    def on_markers(raw: bytes) -> None:
        n_markers[0] += 1

    if topic_kind == 'autoware':
        from autoware_perception_msgs.msg import PredictedObjects as out_type
    else:
        out_type = PointCloud2 if topic_kind == 'table' else PredictedAgents
    sub = node.create_subscription(out_type, PATHS[topic_kind][1], on_pred, qos, raw=True)
    node.create_subscription(Float64, PROCESSING, lambda m: processing.append(m.data), qos)
    if markers:
        node.create_subscription(MarkerArray, MARKERS, on_markers, qos, raw=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while sub.get_publisher_count() == 0:  # matched with the node's publisher: then the sender may start
            executor.spin_once(timeout_sec=0.05)
        print('ready', flush=True)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    with open(out, 'w') as fh:
        json.dump({'received': received, 'processing': processing, 'markers': n_markers[0], 'faults': faults}, fh)
    return 0


def _probe_on_node_core() -> tuple[float, float]:
    """`machine.speed_probe` on the core the node is pinned to (the last one), this process's pinning kept."""
    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(cores)})
    try:
        return speed_probe()
    finally:
        os.sched_setaffinity(0, cores)


def _breakdown(timers: Path, sent: dict, received: dict, counted: list) -> dict:
    """Median of each stage (wall / main-thread CPU) and of each hop between the probe and the node, in ms."""
    doc = json.loads(timers.read_text())
    at: dict[tuple[int, int], dict[str, float]] = {}
    for what, stamp, t in doc['events']:
        at.setdefault(tuple(stamp), {})[what] = t
    keep = set(counted)
    hops = {'input hop (probe publish -> node callback)': [], 'hand-over (callback -> main thread)': [],
            'main thread (take -> published)': [], 'output hop (published -> probe callback)': []}
    for s, e in at.items():
        if s not in keep or s not in received or len(e) < 3:
            continue
        values = (e['callback'] - sent[s], e['taken'] - e['callback'], e['published'] - e['taken'],
                  received[s] - e['published'])
        for key, v in zip(hops, values, strict=True):
            hops[key].append(v * 1e3)
    out = {k: round(float(np.median(v)), 2) for k, v in hops.items() if v}
    late = np.array(hops['output hop (published -> probe callback)'])
    if late.size:  # a DDS repair (dropped fragments re-sent) shows as an output hop of ~10 ms or more
        out['output hop p90'] = round(float(np.percentile(late, 90)), 2)
        out['output hop > 5 ms, share of frames'] = round(float(np.mean(late > 5.0)), 3)
    first = min(sent, key=sent.get)  # the first frame apart: where its extra time goes
    if first in at and first in received and len(at[first]) >= 3:
        e = at[first]
        marks = (sent[first], e['callback'], e['taken'], e['published'], received[first])
        out['first frame'] = {k: round((b - a) * 1e3, 2) for k, a, b in zip(hops, marks[:-1], marks[1:], strict=True)}
        out['first frame'].update({f'{name} wall / cpu': [round(v, 3) for v in rows[0]]
                                   for name, rows in doc['stages'].items() if rows})
    skip = 10
    for name, rows in doc['stages'].items():
        a = np.array(rows[skip:] if len(rows) > 2 * skip else rows).reshape(-1, 2)
        if a.size:
            out[f'{name} wall / cpu'] = [round(float(np.median(a[:, 0])), 3), round(float(np.median(a[:, 1])), 3)]
    return out


def _exit_counters(log: Path) -> dict:
    """The node's counters as it logged them when it stopped ({} if it did not)."""
    for line in log.read_text(errors='replace').splitlines():
        if 'stopping on signal; counters ' in line:
            return json.loads(line.split('counters ', 1)[1])
    return {}


def _ready_field(log: Path, name: str) -> str:
    """What the node's ready line says after `name=` (to the line's end), or 'not logged'."""
    return next((line.split(f'{name}=', 1)[1].strip() for line in log.read_text(errors='replace').splitlines()
                 if 'ready:' in line and f'{name}=' in line), 'not logged')


def _start_node(log_dir: Path, site: str, qos_depth: int, method: str,
                timers: Path | None = None, extra: tuple[str, ...] = ()) -> tuple[subprocess.Popen, Path, float]:
    """The node process, its log, and the seconds from its start to its 'ready:' line."""
    params = [f'site:={site}', f'qos_depth:={qos_depth}', f'method:={method}', *extra]
    if timers is None:
        return installed_node.start(log_dir, params)
    # the same node code, through the timers of _timed_node
    env = dict(os.environ, **{TIMERS_ENV: str(timers)})
    return installed_node.start(log_dir, params, cmd=[sys.executable, str(Path(__file__).resolve()), '--timed-node'],
                                env=env)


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
    ap.add_argument('--breakdown', action='store_true', help='time the stages inside the node (see the module doc)')
    ap.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                    help='extra node parameter, e.g. publish_modes:=most_likely (repeatable)')
    ap.add_argument('--paths', default='table,typed,typed,table',
                    help='node runs in this order (table, typed, autoware; repeated paths are pooled). The default '
                         'ABBA order cancels the drift between runs (the second run in one process was about 5 ms '
                         'slower, whichever path it was)')
    ap.add_argument('--probe-keep-heap', action='store_true',
                    help="the receiver keeps its heap as the node does (`node.keep_heap`), as "
                         'docs/node.md "Memory" advises a consumer of the full prediction set')
    ap.add_argument('--no-pin', action='store_true',
                    help='do not pin the node to the last core and the sender and receiver to the others')
    args = ap.parse_args()

    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    log_dir = Path(tempfile.mkdtemp(prefix='bench_node_'))
    os.environ.setdefault('ROS_LOG_DIR', str(log_dir))
    messages = _frames(args.bag, args.agents, args.passes, gap=5.0)
    n_agents = [codec.decode_objects(m).objects.size for m in messages[:5]]

    probe = [_probe_on_node_core()]
    results = [_run(args, messages, n_agents, log_dir, path) for path in args.paths.split(',')]
    probe.append(_probe_on_node_core())
    pooled: dict[str, list[float]] = {}
    for r in results:
        pooled.setdefault(r['path'], []).extend(r.pop('_latencies'))
    summary = {p: {'runs': sum(r['path'] == p for r in results), 'median': round(float(np.median(v)), 2),
                   'p90': round(float(np.percentile(v, 90)), 2), 'p99': round(float(np.percentile(v, 99)), 2)}
               for p, v in pooled.items()}
    summary['machine_probe_ms (core, memory; before, after)'] = [[round(v, 3) for v in p] for p in probe]
    summary['startup_to_ready_s'] = [r['startup_to_ready_s'] for r in results]
    summary['first_frame_latency_ms'] = [r['first_frame_latency_ms'] for r in results]
    if 'table' in pooled and 'typed' in pooled:
        typed, table = summary['typed']['median'], summary['table']['median']
        summary['typed - table median_ms'] = round(typed - table, 2)
        summary['targets'] = {'typed median <= 25 ms': typed <= 25.0,
                              'typed within 3 ms of table': typed - table <= 3.0}
    summary['targets (150 agents)'] = {f'{p} median <= 12 ms, p99 <= 25 ms': summary[p]['median'] <= 12.0
                                       and summary[p]['p99'] <= 25.0 for p in pooled}
    summary['targets (150 agents)']['first answered frame within 100 ms'] = all(
        r['first_frame_latency_ms'] is not None and r['first_frame_latency_ms'] <= 100.0 for r in results)
    print(json.dumps({'runs': results, 'summary': summary}, indent=2))
    ok = all(r['lost'] == 0 and r['node_exit'] == 0 and r['receiver_exit'] == 0 for r in results)
    if not ok:
        print('bench: a frame was lost (neither answered nor dropped by the node), or a process failed',
              file=sys.stderr)
    return 0 if ok else 1


def _run(args, messages, n_agents, log_dir, path: str) -> dict:
    """One node run on one output path; the result document of that path."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import PointCloud2

    timers = log_dir / f'timers-{path}-{len(list(log_dir.glob("timers-*")))}.json' if args.breakdown else None
    extra, topic = PATHS[path]
    extra = tuple(extra) + tuple(args.param)
    pin = not args.no_pin and len(CORES) > 1
    if pin:  # the node (started from here) inherits the last core; sender and receiver take the others
        os.sched_setaffinity(0, {CORES[-1]})
    try:
        proc, log, startup_s = _start_node(log_dir, args.site, args.qos_depth, args.method, timers, extra)
    finally:
        if pin:
            os.sched_setaffinity(0, set(CORES[:-1]))
    rss_ready = installed_node.status_mb(proc.pid, default=float('nan'))
    arrivals = log_dir / f'received-{path}-{proc.pid}.json'
    receiver = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), '--receiver', path, str(arrivals),
                                 str(int(args.markers)), str(int(args.probe_keep_heap))], stdout=subprocess.PIPE)
    load_before = os.getloadavg()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'bench_node_latency_{path}')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    sent: dict[tuple[int, int], float] = {}
    if path == 'autoware':
        from autoware_perception_msgs.msg import TrackedObjects
        pub, messages = node.create_publisher(TrackedObjects, INPUT, qos), _as_tracked(messages)
    else:
        pub = node.create_publisher(PointCloud2, INPUT, qos)
    stamps = [header_stamp(m) for m in messages]
    try:
        if not select.select([receiver.stdout], [], [], 30)[0] or receiver.stdout.readline().strip() != b'ready':
            raise SystemExit('bench: the receiver did not match the node\'s publisher')
        end = time.monotonic() + 30
        while pub.get_subscription_count() == 0:
            if time.monotonic() > end:
                raise SystemExit('bench: node not connected')
            time.sleep(0.02)
        time.sleep(1.0)
        t0 = time.monotonic() + 0.2
        for k, raw in enumerate(messages):
            due = t0 + k / args.rate
            while (delay := due - time.monotonic()) > 0:
                time.sleep(delay)
            sent[stamps[k]] = time.monotonic()
            pub.publish(raw)
        time.sleep(1.0)  # the last answers
    finally:
        load_after = os.getloadavg()
        rss_end = installed_node.status_mb(proc.pid, default=float('nan')) if proc.poll() is None else float('nan')
        receiver.send_signal(signal.SIGINT)
        receiver_rc = receiver.wait(timeout=20)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown()
    doc = json.loads(arrivals.read_text()) if receiver_rc == 0 else {'received': [], 'processing': [], 'markers': 0}
    received = {tuple(s): t for s, t in doc['received']}
    processing = doc['processing']

    counted = stamps[args.warmup:]
    lat = np.array([(received[s] - sent[s]) * 1e3 for s in counted if s in received])
    counters = _exit_counters(log)
    dropped = int(counters.get('dropped_queue', 0))
    proc_ms = np.array(processing[args.warmup:])
    result = {
        'path': path, 'topic': topic,
        'data': f'real NGSIM, {args.bag.name}, first {args.agents} vehicles by id per frame ({n_agents[0]} sent)',
        'method': args.method, 'rate_hz': args.rate, 'frames_sent': len(messages), 'frames_counted': len(counted),
        'answered': len(received), 'dropped_by_node': dropped,
        # the latest policy drops a frame that waited behind a slow one (counted): that is the policy, not a loss
        'lost': len(messages) - len(received) - dropped, 'markers_subscribed': args.markers,
        'markers_received': doc['markers'],
        'latency_ms': {'median': float(np.median(lat)), 'p90': float(np.percentile(lat, 90)),
                       'p99': float(np.percentile(lat, 99)), 'max': float(lat.max())},
        'node_processing_ms': {'median': float(np.median(proc_ms)), 'p99': float(np.percentile(proc_ms, 99))},
        'machine': f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, no GPU',
        'load_avg_before_after': [round(load_before[0], 2), round(load_after[0], 2)],
        'startup_to_ready_s': round(startup_s, 2),
        'first_frame_latency_ms': round((received[stamps[0]] - sent[stamps[0]]) * 1e3, 2) if stamps[0] in received
        else None,
        'rss_mb_ready_end': [round(rss_ready, 1), round(rss_end, 1)],
        'node_exit': rc, 'receiver_exit': receiver_rc,
        'pinned': f'node on core {CORES[-1]}, sender and receiver on {CORES[:-1]}' if pin else 'no',
        'node_dds': _ready_field(log, 'dds').split(' heap=')[0],
        'node_heap': _ready_field(log, 'heap').split(' warm=')[0],
        'node_warm': _ready_field(log, 'warm').split(' gc=')[0],
        'node_gc': _ready_field(log, 'gc'),
        'probe_keep_heap': bool(args.probe_keep_heap),
        # minor page faults the receiver took per prediction message (after the warm-up frames)
        'receiver_faults_per_message': float(np.median(doc.get('faults', [])[args.warmup:] or [float('nan')])),
    }
    if timers is not None:
        result['breakdown_ms'] = _breakdown(timers, sent, received, counted)
    result['_latencies'] = lat.tolist()
    return result


if __name__ == '__main__':
    if sys.argv[1:2] == ['--receiver']:
        sys.exit(_receiver(sys.argv[2], sys.argv[3], sys.argv[4] == '1', sys.argv[5] == '1'))
    sys.exit(_timed_node() if sys.argv[1:2] == ['--timed-node'] else main())
