"""Property-based fuzz of the node's input decoders (hypothesis): nothing escapes, every rejection is counted.

Three generators: random bytes; random valid-but-odd PointCloud2 tables (any subset and order of
fields, any compatible datatype and byte order, NaN / inf / huge values, negative and repeated
ids); random Autoware TrackedObjects (any label, NaN poses, zero quaternions, polygons, empty
classifications). Each goes through the decoders and through `PredictorNode.process` of a real
node object (rclpy node in this process, Predictor with the bundled I-80 map); the node's
counters must add up.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from node_support import in_process_nodes

from flash_ros.frame import OBJECT_DTYPE
from flash_ros.ros import autoware, codec
from flash_ros.ros.codec import CodecError

pytestmark = pytest.mark.ros

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from([0.0, 1e39, -1e39, 5e5, 4.2e6])
FIELD_TYPES = {'f': ['<f4', '>f4', '<f8', '>f8'], 'i': ['<u4', '>u4', '<i4', '>i4', '<u2', '<i2', 'u1', 'i1']}


@pytest.fixture(scope='module')
def node_app():
    """PredictorNodes of the real code on an rclpy node of this process (no executor: process() is called)."""
    with in_process_nodes('fuzz_predictor') as make:
        apps = {kind: make() for kind in ('table', 'autoware')}
        # the Autoware subscription needs the package (not importable in this process); process() only reads
        # input_type to pick the decoder, so the second node object decodes TrackedObjects like a real one
        apps['autoware'].input_type = 'autoware'
        yield apps


def _check_counters(app) -> None:
    c = app.counters
    assert c.received == c.answered + c.rejected
    assert c.rejected == c.rejected_decode + c.rejected_frame_id + c.rejected_stale + c.rejected_predict


@SETTINGS
@given(data=st.binary(max_size=400))
def test_random_bytes(node_app, data):
    for decode in (lambda b: codec.decode_objects(b), lambda b: autoware.decode_tracked(b, autoware.UuidIds(1.0))):
        try:
            decode(data)
        except CodecError:
            pass
    for app in node_app.values():
        before = app.counters.rejected
        assert app.process(data) in (True, False)
        _check_counters(app)
        if len(data) < 12:
            assert app.counters.rejected == before + 1


@st.composite
def odd_tables(draw):
    names = ['id', 'x', 'y', 'z', 'yaw', 'vx', 'vy', 'length', 'width', 'class', 'extra']
    chosen = draw(st.lists(st.sampled_from(names), unique=True, min_size=1, max_size=len(names)))
    dtypes = []
    for name in chosen:
        kind = 'i' if name in ('id', 'class') and draw(st.booleans()) else draw(st.sampled_from(['f', 'i']))
        dtypes.append((name, draw(st.sampled_from(FIELD_TYPES[kind]))))
    n = draw(st.integers(0, 40))
    table = np.zeros(n, np.dtype(dtypes))
    for name, dt in dtypes:
        if np.dtype(dt).kind == 'f':
            with np.errstate(over='ignore'):  # 1e39 as float32 is inf: one of the odd values wanted
                table[name] = draw(st.lists(FLOATS, min_size=n, max_size=n))
        else:
            info = np.iinfo(np.dtype(dt))
            table[name] = draw(st.lists(st.integers(max(info.min, -5), min(info.max, 60)), min_size=n, max_size=n))
    stamp = draw(st.floats(0, 2e9))
    frame_id = draw(st.sampled_from(['map', 'map', 'odom', '']))
    return table, stamp, frame_id


@SETTINGS
@given(case=odd_tables())
def test_odd_tables(node_app, case):
    table, stamp, frame_id = case
    raw = codec.serialize(codec.table_msg(table, stamp, frame_id), codec.POINTCLOUD2)
    stats = {}
    try:
        frame = codec.decode_objects(raw, stats=stats)
    except CodecError:
        frame = None
    if frame is not None:
        assert stats['received'] == table.size and stats['rejected'] == table.size - frame.objects.size
        assert frame.objects.dtype == OBJECT_DTYPE
        for name in OBJECT_DTYPE.names:
            if OBJECT_DTYPE[name].kind == 'f':
                assert np.isfinite(frame.objects[name]).all()
        assert np.unique(frame.objects['id']).size == frame.objects.size
    app = node_app['table']
    app.predictor.reset()
    app._last_stamp = None
    before = (app.counters.answered, app.counters.rejected)
    ok = app.process(raw)
    _check_counters(app)
    assert (app.counters.answered, app.counters.rejected) == (before[0] + ok, before[1] + (not ok))
    if frame is None or frame_id != 'map':
        assert not ok


@st.composite
def tracked_objects(draw):
    store = codec.TYPESTORE
    autoware.register(store)
    T = store.types
    P = autoware.PKG + '/msg/'
    vec = T['geometry_msgs/msg/Vector3']
    objs = []
    for _ in range(draw(st.integers(0, 12))):
        f = lambda: draw(FLOATS)  # noqa: E731
        pose = T['geometry_msgs/msg/Pose'](position=T['geometry_msgs/msg/Point'](x=f(), y=f(), z=f()),
                                           orientation=T['geometry_msgs/msg/Quaternion'](x=f(), y=f(), z=f(), w=f()))
        twist = T['geometry_msgs/msg/TwistWithCovariance'](
            twist=T['geometry_msgs/msg/Twist'](linear=vec(x=f(), y=f(), z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        accel = T['geometry_msgs/msg/AccelWithCovariance'](
            accel=T['geometry_msgs/msg/Accel'](linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        kin = T[P + 'TrackedObjectKinematics'](
            pose_with_covariance=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=np.zeros(36)),
            orientation_availability=draw(st.integers(0, 255)), twist_with_covariance=twist,
            acceleration_with_covariance=accel, is_stationary=draw(st.booleans()))
        pts = [T['geometry_msgs/msg/Point32'](x=np.float32(draw(st.floats(-50, 50))), y=np.float32(f() % 7), z=0.0)
               for _ in range(draw(st.integers(0, 4)))]
        shape = T[P + 'Shape'](type=draw(st.integers(0, 5)), footprint=T['geometry_msgs/msg/Polygon'](points=pts),
                               dimensions=vec(x=f(), y=f(), z=f()))
        labels = [T[P + 'ObjectClassification'](label=draw(st.integers(0, 255)),
                                                probability=np.float32(draw(st.floats(0, 1))))
                  for _ in range(draw(st.integers(0, 3)))]
        uuid = np.frombuffer(draw(st.binary(min_size=16, max_size=16)), np.uint8)
        objs.append(T[P + 'TrackedObject'](object_id=T['unique_identifier_msgs/msg/UUID'](uuid=uuid),
                                           existence_probability=np.float32(0.5), classification=labels,
                                           kinematics=kin, shape=shape))
    head = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=draw(st.integers(0, 2**31 - 1)),
                                                                           nanosec=draw(st.integers(0, 999_999_999))),
                                    frame_id=draw(st.sampled_from(['map', 'base_link'])))
    msg = T[autoware.TRACKED_OBJECTS](header=head, objects=objs)
    return store.serialize_cdr(msg, autoware.TRACKED_OBJECTS), len(objs)


@SETTINGS
@given(case=tracked_objects())
def test_random_tracked_objects(node_app, case):
    raw, n = case
    stats = {}
    frame = autoware.decode_tracked(raw, autoware.UuidIds(1.0), stats=stats)  # valid CDR: always a frame
    assert stats['received'] == n and stats['rejected'] == n - frame.objects.size
    assert stats['rejected'] == stats['not_predicted'] + stats['nonfinite'] + stats['duplicates']
    for name in ('x', 'y', 'yaw', 'vx', 'vy', 'length', 'width'):
        assert np.isfinite(frame.objects[name]).all(), name
    app = node_app['autoware']
    app.predictor.reset()
    app._last_stamp = None
    before = app.counters.rows_not_predicted
    ok = app.process(raw)
    _check_counters(app)
    if ok:
        assert app.counters.rows_not_predicted == before + stats['not_predicted']


def test_stale_frames_rejected_by_max_input_age(node_app):
    """max_input_age against the node clock: an old frame is rejected and counted, a fresh one answered."""
    import time as _time

    from flash_ros.frame import Frame

    app = node_app['table']
    objs = np.zeros(3, OBJECT_DTYPE)
    objs['id'], objs['x'], objs['vx'] = [1, 2, 3], [0.0, 10.0, 20.0], 5.0
    objs['length'], objs['width'] = 4.5, 1.8  # a 0 x 0 m object is rejected by the gates
    app.max_input_age = 0.5
    try:
        before = (app.counters.rejected_stale, app.counters.answered)
        now = _time.time()
        assert not app.process(codec.encode_objects(Frame(now - 3.0, objs)))
        assert app.process(codec.encode_objects(Frame(_time.time(), objs)))
        assert (app.counters.rejected_stale, app.counters.answered) == (before[0] + 1, before[1] + 1)
        assert 'over max_input_age 0.5 s' in app.counters.last_error
    finally:
        app.max_input_age = 0.0
    _check_counters(app)
