"""Process tests of the installed node over real DDS: typed output, repeated stamps, frames, diagnostics, latest.

One node (site i80, default parameters: input_queue latest) gets real I-80 frames (the bundled
real NGSIM bag, 150 vehicles a frame) from an rclpy probe in this process. The tests run in
file order on the same node; each sends in lock step (a frame after the previous one was
processed) except the overload test, which sends a burst.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from node_support import NodeProcess, TypedProbe

from flash_ros.frame import Frame
from flash_ros.ros import bag as bagio
from flash_ros.ros import codec, diagnostics
from flash_ros.ros.node import header_stamp

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
N_AGENTS = 150


@pytest.fixture(scope='module')
def frames() -> list[Frame]:
    out = []
    for f in bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'):
        objs = f.objects[np.argsort(f.objects['id'])][:N_AGENTS]
        out.append(Frame(f.stamp, objs, f.frame_id))
    return out


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    node = NodeProcess(tmp_path_factory.mktemp('interop'), '-p', 'site:=i80')
    probe = None
    try:
        node.wait_ready()
        probe = TypedProbe()
        probe.wait_connected()
        yield node, probe
        assert node.alive(), node.log()
        assert node.signal(signal.SIGTERM, timeout=5.0) == 0
    finally:
        if probe is not None:
            probe.close()
        node.close()


def _agents(raw: bytes):
    from flash_msgs.msg import PredictedAgents
    from rclpy.serialization import deserialize_message

    return deserialize_message(raw, PredictedAgents)


def test_table_in_flash_msgs_out(session, frames):
    node, probe = session
    for f in frames[:12]:
        probe.send(codec.encode_objects(f))
    probe.wait_for(lambda: len(probe.objects) >= 12 and len(probe.predictions) >= 12, 30, '12 typed answers')
    c = probe.counters
    assert c['answered'] == 12 and c['rejected'] == 0 and c['dropped_queue'] == 0
    for f, raw, table_raw in zip(frames[:12], probe.objects[:12], probe.predictions[:12], strict=True):
        msg = _agents(raw)
        assert header_stamp(raw) == header_stamp(table_raw) == header_stamp(codec.encode_objects(f))
        assert msg.header.frame_id == 'map'
        assert [a.state.id for a in msg.agents] == f.objects['id'].tolist()
        assert [a.state.x for a in msg.agents] == f.objects['x'].tolist()  # float64 end to end
        table = codec.decode_predictions(table_raw).table
        assert sum(len(a.modes) for a in msg.agents) * 50 == table.size
        for a in msg.agents[::25]:
            probs = [m.probability for m in a.modes]
            assert probs == sorted(probs, reverse=True) and abs(sum(probs) - 1) < 1e-5
            best = a.modes[0]
            rows = table[(table['id'] == a.state.id) & (table['goal'] == best.goal_id)]
            assert [p.x for p in best.points] == rows['x'].tolist()
            assert np.array_equal(np.float32([p.cov_yy for p in best.points]), rows['cov_yy'])


def test_repeated_stamp_is_answered_without_reset(session, frames):
    node, probe = session
    before = dict(probe.counters)
    n_obj = len(probe.objects)
    probe.send(codec.encode_objects(frames[11]))  # the previous frame again, same stamp
    probe.send(codec.encode_objects(frames[12]))
    probe.wait_for(lambda: len(probe.objects) >= n_obj + 2, 30, 'the answers to the repeated frame and the next')
    c = probe.counters
    assert c['answered'] == before['answered'] + 2 and c['rejected'] == before['rejected']
    assert c['repeated_stamps'] == before['repeated_stamps'] + 1
    repeat, after = _agents(probe.objects[n_obj]), _agents(probe.objects[n_obj + 1])
    assert len(repeat.agents) == len(after.agents) == N_AGENTS
    assert 'state reset' not in node.log() and 'LinAlgError' not in node.log()
    # no reset: the posteriors carried over (a reset would start every goal from its prior again)
    assert any(len(a.modes) > 1 and a.modes[0].probability > 0.6 for a in after.agents)


def test_other_frame_id_is_rejected_counted_and_named(session, frames):
    node, probe = session
    before = dict(probe.counters)
    f = frames[13]
    probe.send(codec.encode_objects(Frame(f.stamp, f.objects, 'odom')))
    c = probe.counters
    assert c['rejected_frame_id'] == before['rejected_frame_id'] + 1 and c['answered'] == before['answered']
    end = time.monotonic() + 10
    while "frame 'odom', the map is in 'map'" not in node.log() and time.monotonic() < end:
        time.sleep(0.05)
    assert "frame 'odom', the map is in 'map'" in node.log()


def _wait_levels(probe, since: int, predicate, timeout: float, what: str) -> dict[str, int]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for levels in probe.levels(since):
            if predicate(levels):
                return levels
        time.sleep(0.05)
    pytest.fail(f'no /diagnostics message with {what} within {timeout} s: {probe.levels(since)}')


def test_diagnostics_levels(session, frames):
    node, probe = session
    # the window that holds the rejected frame: rejected frames not OK
    _wait_levels(probe, 0, lambda lv: lv['rejected frames'] >= diagnostics.WARN, 5, 'a rejected frame')
    # idle: no input is a warning, and nothing is rejected
    since = len(probe.diagnostics)
    idle = _wait_levels(probe, since, lambda lv: lv['input'] == diagnostics.WARN, 5, 'no input')
    assert idle['rejected frames'] == idle['queue drops'] == diagnostics.OK
    # every agent off the map (the map or the frame is wrong): an error
    since = len(probe.diagnostics)
    f = frames[14]
    far = f.objects.copy()
    far['y'] += 150.0  # off every lane, but within the gates' map_margin (farther rows are rejected at the door)
    probe.send(codec.encode_objects(Frame(f.stamp, far, f.frame_id)))
    lv = _wait_levels(probe, since, lambda lv: lv['agents off the map'] == diagnostics.ERROR, 5, 'agents off the map')
    assert lv['input'] == diagnostics.OK
    assert probe.counters['off_map'] >= N_AGENTS
    # and real traffic again: the off-map status recovers
    since = len(probe.diagnostics)
    for f in frames[20:32]:
        probe.send(codec.encode_objects(f))
    _wait_levels(probe, since, lambda lv: lv['agents off the map'] == diagnostics.OK and lv['input'] == diagnostics.OK,
                 5, 'traffic on the map')


def test_latest_drops_under_overload_and_answers_the_newest(session, frames):
    node, probe = session
    before = dict(probe.counters)
    n_obj = len(probe.objects)
    burst = frames[40:80]
    raws = [codec.encode_objects(f) for f in burst]
    since = len(probe.diagnostics)
    for raw in raws:  # far faster than the node answers (about 20 ms a frame)
        probe.pub.publish(raw)
    newest = header_stamp(raws[-1])
    probe.wait_for(lambda: any(header_stamp(r) == newest for r in probe.objects[n_obj:]), 30, 'the newest frame')
    time.sleep(0.3)
    c = probe.counters
    answered = c['answered'] - before['answered']
    dropped = c['dropped_queue'] - before['dropped_queue']
    received = c['received'] - before['received']
    assert dropped > 0 and answered < len(burst) and answered == received
    # what reached the node was either answered or dropped and counted; the DDS reader's own history
    # (qos_depth 10, KEEP_LAST) may also have dropped some of a 40-frame burst before the node saw them
    assert received + dropped <= len(burst)
    stamps = [header_stamp(r) for r in probe.objects[n_obj:]]
    assert stamps == sorted(stamps)  # answered in order, a subset of the burst
    _wait_levels(probe, since, lambda lv: lv['queue drops'] >= diagnostics.WARN, 5, 'queue drops')


def test_input_thread_runs_the_subscriptions_qos_events(session, frames):
    """The input subscription and its QoS events are waited on by the node's input thread, not the executor
    (node.read_input): a best-effort publisher on the input still gets rclpy's incompatible-QoS warning, and the
    node, its executor and its input thread go on (a reliable frame after it is answered)."""
    from node_support import INPUT
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2

    node, probe = session
    best_effort = probe.node.create_publisher(PointCloud2, INPUT, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    try:
        end = time.monotonic() + 20
        while 'offering incompatible QoS' not in node.log() and time.monotonic() < end:
            time.sleep(0.05)
        warning = next((line for line in node.log().splitlines() if 'offering incompatible QoS' in line), '')
        assert 'input/objects' in warning and 'RELIABILITY' in warning, node.log()[-2000:]
    finally:
        probe.node.destroy_publisher(best_effort)
    n_obj = len(probe.objects)
    probe.send(codec.encode_objects(frames[90]))
    probe.wait_for(lambda: len(probe.objects) > n_obj, 10, 'the frame after the best-effort publisher')
    assert node.alive()
