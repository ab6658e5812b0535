"""A hostile tracker over real DDS: one fault per frame between clean real frames, for every input type.

The installed node (site i80) gets, in lock step, the hostile scene of `hostile.py` (real I-80
traffic, 60 vehicles; every third frame has one fault: x = 1e308, y = -1e6, negative size, an all-zero
object, a 60 m length, a 9 m width, 150 m/s, class 9, NaN, inf, a duplicated id elsewhere). Checks: each
fault is rejected and counted (decoder or gate counters, /diagnostics "input rows"); every clean frame is
answered in full; every published prediction equals that of an in-process run in which the faulty row
was simply absent (positions within 1e-9 m); no published message (prediction table, PredictedAgents)
holds a non-finite number.

INPUTS is the hook per input type (message class, encoder, node arguments). Autoware's TrackedObjects
are covered at the core level (test_core_gates.py, through the Autoware decoder); their DDS case is an
INPUTS entry once the real autoware_perception_msgs is in the environment.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from hostile import FAULTS, all_finite, assert_same_predictions, faulty, scene
from node_support import NodeProcess, TypedProbe, autoware_env

from flash_ros import gates
from flash_ros.config import PredictorConfig
from flash_ros.predictor import Predictor
from flash_ros.ros import autoware, bag, codec, diagnostics, typed
from flash_ros.ros.node import header_stamp

pytestmark = pytest.mark.ros  # the installed node over real DDS


@dataclass
class Input:
    msg_class: Callable[[], type]  # the rclpy message class the probe publishes
    encode: Callable  # Frame -> CDR bytes of that message
    msgtype: str  # its type name for bag.decode_frame (the in-process reference decodes the same bytes)
    node_args: tuple[str, ...] = ()
    env: Callable[[], dict[str, str]] | None = field(default=None)  # the node's environment (None: the test's)


def _pointcloud2():
    from sensor_msgs.msg import PointCloud2
    return PointCloud2


def _flash_tracked():
    from flash_msgs.msg import TrackedObjects
    return TrackedObjects


def _autoware_tracked():
    from autoware_perception_msgs.msg import TrackedObjects  # the real package (make build)
    return TrackedObjects


INPUTS = {
    'table': Input(_pointcloud2, codec.encode_objects, codec.POINTCLOUD2),
    'flash': Input(_flash_tracked, typed.encode_tracked_objects, typed.TRACKED_OBJECTS, ('-p', 'input_type:=flash')),
    'autoware': Input(_autoware_tracked, autoware.encode_tracked_objects, autoware.TRACKED_OBJECTS,
                      ('-p', 'input_type:=autoware'), env=autoware_env),
}


@pytest.fixture(scope='module', params=sorted(INPUTS))
def session(request, shared_ngsim, tmp_path_factory):
    kind = request.param
    spec = INPUTS[kind]
    hit, absent, where = faulty(scene(shared_ngsim), kind)
    raws = [spec.encode(f) for f in hit]
    node = NodeProcess(tmp_path_factory.mktemp(f'hostile_{kind}'), '-p', 'site:=i80', '-p', 'qos_depth:=100',
                       *spec.node_args, env=spec.env() if spec.env else None)
    probe = None
    try:
        node.wait_ready()
        probe = TypedProbe(name=f'hostile_probe_{kind}', input_class=spec.msg_class())
        probe.wait_connected()
        for raw in raws:
            probe.send(raw, timeout=120.0)
        probe.wait_for(lambda: len(probe.predictions) >= len(raws) and len(probe.objects) >= len(raws), 30.0,
                       'every answer')
        # the reference: the same bytes without the faulty rows, decoded and predicted in this process
        bag.register_types()
        ref = Predictor(PredictorConfig(site='i80'))
        want = [ref.step(bag.decode_frame(spec.encode(f), spec.msgtype)).table for f in absent]
        end = time.monotonic() + 5.0  # /diagnostics is 1 Hz (probe.levels takes the probe's lock: not in wait_for)
        while not any(lv.get('input rows', 0) >= diagnostics.WARN for lv in probe.levels()):
            assert time.monotonic() < end, f'no /diagnostics "input rows" warning: {probe.levels()}'
            time.sleep(0.1)
        yield kind, hit, where, raws, want, node, probe
    finally:
        if probe is not None:
            probe.close()
        node.close()


_NODE_IDS: dict[int, int] = {}  # the node's uint32 id of a UUID -> the id the UUID embeds, filled frame by frame
_UUID_IDS = {}


def _embedded_ids(table: np.ndarray, raw: bytes, k: int) -> np.ndarray:
    """`table` with the node's ids replaced by the embedded ones, re-sorted by (id, goal, t) as the node sorts."""
    if k == 0:
        _NODE_IDS.clear()
        _UUID_IDS['node'] = autoware.UuidIds(drop_after=PredictorConfig().drop_after)  # as the node's
        _UUID_IDS['embedded'] = autoware.UuidIds(drop_after=float('inf'), embedded_ids=True)
    node = autoware.decode_tracked(raw, _UUID_IDS['node']).objects['id']
    embedded = autoware.decode_tracked(raw, _UUID_IDS['embedded']).objects['id']
    _NODE_IDS.update(zip(node.tolist(), embedded.tolist(), strict=True))
    out = table.copy()
    out['id'] = [_NODE_IDS[int(i)] for i in table['id']]
    return out[np.lexsort((out['t'], out['goal'], out['id']))]


def test_every_prediction_equals_the_run_without_the_faulty_row(session):
    kind, hit, where, raws, want, node, probe = session
    assert len(probe.predictions) == len(raws)
    for k, (raw, got_raw) in enumerate(zip(raws, probe.predictions, strict=True)):
        assert header_stamp(got_raw) == header_stamp(raw)
        got = codec.decode_predictions(got_raw).table
        if kind == 'autoware':  # the node numbers UUIDs as it first sees them: back to the ids they embed
            got = _embedded_ids(got, raw, k)
        what = f'{kind}, frame {k} ({where[k].name if k in where else "clean"})'
        assert_same_predictions(got, want[k], what)
        if k not in where:  # a clean frame is answered in full
            assert np.array_equal(np.unique(got['id']), np.sort(hit[k].objects['id'])), what


def test_no_published_message_holds_a_non_finite_number(session):
    from flash_msgs.msg import PredictedAgents
    from rclpy.serialization import deserialize_message

    kind, hit, where, raws, want, node, probe = session
    for raw in probe.predictions:
        assert all_finite(codec.decode_predictions(raw).table)
    state_fields = ('x', 'y', 'z', 'yaw', 'vx', 'vy', 'speed', 'accel', 'length', 'width')
    point_fields = ('x', 'y', 'yaw', 'speed', 'cov_xx', 'cov_xy', 'cov_yy', 't')
    for raw in probe.objects:
        msg = deserialize_message(raw, PredictedAgents)
        for a in msg.agents:
            assert np.isfinite([getattr(a.state, n) for n in state_fields]).all(), (kind, a.state)
            for m in a.modes:
                assert np.isfinite(m.probability)
                assert np.isfinite([[getattr(p, n) for n in point_fields] for p in m.points]).all(), (kind, a.state.id)


def test_each_fault_is_rejected_and_counted(session):
    kind, hit, where, raws, want, node, probe = session
    c = probe.counters
    assert c['received'] == c['answered'] == len(raws) and c['rejected'] == 0
    assert c['rows_rejected'] + c['rows_gated'] == len(where), c  # exactly one row per faulty frame
    assert c['fresh_tracks'] == 0 and c['modes_dropped'] == 0 and c['agents_guarded'] == 0, c
    gated = [f.reason for f in where.values() if f.reason in gates.REASONS and f.reason not in ('nonfinite',
                                                                                               'duplicate')]
    for reason in set(gated):
        assert c[f'gate_{reason}'] == gated.count(reason), (reason, c)
    decoded = [f.reason for f in where.values() if f.reason in ('nonfinite', 'duplicate')]
    assert c['rows_nonfinite'] == decoded.count('nonfinite') and c['rows_duplicate'] == decoded.count('duplicate'), c
    assert {f.name for f in where.values()} == {f.name for f in FAULTS if kind in f.formats}
    assert node.alive() and 'Traceback' not in node.log(), node.log()
    assert 'RuntimeWarning' not in node.log(), node.log()
