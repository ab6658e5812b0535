"""replay: a live rclpy subscriber (real DDS, domain isolated by conftest) gets every message, count and bytes."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from flash_ros.cli import ngsim_to_bag
from flash_ros.cli.replay import parse_remaps
from flash_ros.ros import bag as bagio
from flash_ros.ros.codec import decode_objects


@pytest.fixture(scope='module')
def short_bag(shared_ngsim, tmp_path_factory):
    out = tmp_path_factory.mktemp('replay') / 'i80_3s'
    src = shared_ngsim / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'
    assert ngsim_to_bag.main(['--site', 'i80', '--duration', '3', '--no-progress', '-o', str(out), str(src)]) == 0
    return out


@pytest.mark.ros
def test_live_subscriber_receives_every_message(short_bag, repo_root):
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String

    expected = [m.data for m in bagio.read_raw(short_bag, ['/objects'])]
    assert len(expected) == 30
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node('replay_test_sub', context=ctx)
    got, meta, clocks, arrival = [], [], [], []
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

    def on_objects(data):
        got.append(data)
        arrival.append(time.monotonic())

    node.create_subscription(PointCloud2, '/predictor/input/objects', on_objects, reliable, raw=True)
    node.create_subscription(String, '/flash/metadata', meta.append, latched, raw=True)
    node.create_subscription(Clock, '/clock', clocks.append, reliable, raw=True)
    env = dict(os.environ, PYTHONPATH=str(repo_root) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    proc = subprocess.Popen([sys.executable, '-m', 'flash_ros.cli.replay', str(short_bag), '--rate', '2', '--clock',
                             '--topic-remap', '/objects:=/predictor/input/objects', '--wait-for-subscribers', '1',
                             '--wait-timeout', '30'], env=env, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)])
    spinner.start()
    try:
        _, err = proc.communicate(timeout=90)
        deadline = time.monotonic() + 5
        while len(got) < len(expected) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop.set()
        spinner.join()
        proc.kill() if proc.poll() is None else None
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, err
    assert len(got) == len(expected)
    # raw CDR, bit-identical to the bag up to the DDS padding of the payload to a multiple of 4 bytes
    for g, e in zip(got, expected, strict=True):
        g = bytes(g)
        assert g[:len(e)] == e and g[len(e):] == b'\0' * (len(g) - len(e)) and len(g) - len(e) < 4
        assert np.array_equal(decode_objects(g).objects, decode_objects(e).objects)
    assert len(meta) == 1 and len(clocks) == len(expected)
    from flash_ros.ros.codec import CLOCK, TYPESTORE

    times = [TYPESTORE.deserialize_cdr(bytes(c), CLOCK).clock for c in clocks]
    bag_ns = [m.timestamp for m in bagio.read_raw(short_bag, ['/objects'])]
    assert [t.sec * 1_000_000_000 + t.nanosec for t in times] == bag_ns  # /clock = bag time of each message
    # the original 10 Hz timing x rate 2 is honoured: 29 intervals of 0.05 s = 1.45 s (not a speed target;
    # only a lower bound, since sleeping guarantees a minimum and a loaded machine only adds delay)
    span = arrival[-1] - arrival[0]
    assert span > 0.7


def test_remap_syntax():
    assert parse_remaps(['/objects:=/a/b', '/x:=/y']) == {'/objects': '/a/b', '/x': '/y'}
    with pytest.raises(ValueError, match='expects /from:=/to'):
        parse_remaps(['/objects=/a'])


@pytest.mark.ros
def test_missing_topic_and_bag_fail_clearly(short_bag, tmp_path):
    from flash_ros.cli.replay import main

    assert main([str(short_bag), '--topics', '/nope']) == 1
    assert main([str(tmp_path / 'missing_bag')]) == 1
    assert np.isfinite(bagio.topics(short_bag)['/objects'][1])


@pytest.mark.ros
def test_late_subscriber_gets_the_latched_topics(short_bag, repo_root):
    """A subscriber that joins after the replay started still gets /flash/metadata and /map/markers."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from flash_ros.ros.codec import decode_string

    env = dict(os.environ, PYTHONPATH=str(repo_root) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    proc = subprocess.Popen([sys.executable, '-m', 'flash_ros.cli.replay', str(short_bag), '--rate', '10',
                             '--linger', '20'], env=env, stderr=subprocess.PIPE, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=[])
    node = rclpy.create_node('late_sub', context=ctx)
    executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    meta, markers = [], []
    try:
        time.sleep(3.0)  # the timed stream (0.3 s at rate 10) is over; the replayer lingers
        assert proc.poll() is None, proc.stderr.read()
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, '/flash/metadata', meta.append, latched, raw=True)
        node.create_subscription(MarkerArray, '/map/markers', markers.append, latched, raw=True)
        deadline = time.monotonic() + 15
        while (not meta or not markers) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        proc.kill()
        proc.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert len(meta) == 1 and len(markers) == 1
    assert '"site": "i80"' in decode_string(bytes(meta[0]))
