"""The typed outputs and the Autoware conversions, without DDS: CDR bytes checked by rclpy and rosbags.

flash_msgs/PredictedAgents and autoware_perception_msgs/PredictedObjects are written as
vectorised CDR whose layouts come from the packages' .msg files (flash_ros.ros.cdr); these tests
decode them with the packages' generated rclpy types (flash_msgs and Autoware's real package,
built by colcon) and with rosbags from the installed .msg files, check that rclpy re-serializes
them to the same bytes, and compare every field with the prediction table.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from flash_ros.config import PredictorConfig
from flash_ros.frame import OBJECT_DTYPE, Frame, ObjectClass
from flash_ros.predictor import CV_GOAL_ID, Predictor
from flash_ros.ros import autoware, codec, diagnostics, typed
from flash_ros.ros import bag as bagio

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def predicted():
    """(Predictions, AgentState, frame) of the 15th frame of the real I-80 bag, with 3 agents moved off the map."""
    frames = list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))
    pred = Predictor(PredictorConfig(site='i80'))
    for f in frames[:15]:
        objs = f.objects.copy()
        objs['y'][:3] += 150.0  # far from every lane (within the gates' map_margin): the CV fallback
        out = pred.step(Frame(f.stamp, objs, f.frame_id))
    return out, pred.last_agents, objs, pred


@pytest.mark.ros
def test_predicted_agents_layout_matches_rclpy(predicted):
    from flash_msgs.msg import PredictedAgents, PredictedMode
    from rclpy.serialization import deserialize_message

    pred, state, objs, predictor = predicted
    k = typed.steps_of(pred.table)
    assert k == 50
    raw = typed.encode_predicted_agents(pred, state, objs, header_stamp=(1118846985, 123456789), steps=k,
                                        output_dt=0.1)
    msg = deserialize_message(raw, PredictedAgents)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (1118846985, 123456789, 'map')
    assert [a.state.id for a in msg.agents] == sorted(objs['id'].tolist())
    table = pred.table
    by_id = {int(i): objs[objs['id'] == i][0] for i in objs['id']}
    n_off = 0
    for a in msg.agents:
        s = a.state
        row = by_id[s.id]
        assert s.x == row['x'] and s.y == row['y']  # float64 on the wire, exact
        assert np.float32(s.yaw) == row['yaw'] and np.float32(s.vx) == row['vx']
        i = int(np.searchsorted(state.id, s.id))
        assert np.float32(s.speed) == np.float32(state.speed[i]) and s.lane == state.lane[i]
        assert s.object_class == row['class']
        probs = [m.probability for m in a.modes]
        assert probs == sorted(probs, reverse=True) and abs(sum(probs) - 1.0) < 1e-5
        n_off += s.off_map
        if s.off_map:
            assert len(a.modes) == 1 and a.modes[0].goal_id == PredictedMode.CONSTANT_VELOCITY_GOAL
            assert a.modes[0].destination_lane == -1 and s.lane == -1
        for m in a.modes:
            rows = table[(table['id'] == s.id) & (table['goal'] == m.goal_id)]
            assert len(m.points) == k == rows.size
            assert (m.time_step.sec, m.time_step.nanosec) == (0, 100_000_000)
            assert m.goal_type == rows['goal_type'][0] and np.float32(m.probability) == rows['probability'][0]
            if m.goal_id != CV_GOAL_ID:
                assert m.destination_lane == m.goal_id % 100
            p = m.points
            assert [q.x for q in p] == rows['x'].tolist() and [q.y for q in p] == rows['y'].tolist()
            for name in ('yaw', 'speed', 'cov_xx', 'cov_xy', 'cov_yy', 't'):
                assert np.array_equal(np.float32([getattr(q, name) for q in p]), rows[name]), name
    assert n_off == predictor.last_fallback == 3


@pytest.mark.ros
def test_predicted_agents_edge_cases_decode():
    from flash_msgs.msg import PredictedAgents
    from rclpy.serialization import deserialize_message

    from flash_ros.frame import AgentState, Predictions, empty_predictions

    none = AgentState(*(np.zeros(0) for _ in range(10)))
    raw = typed.encode_predicted_agents(Predictions(0.0, empty_predictions()), none, np.zeros(0, OBJECT_DTYPE),
                                        header_stamp=(3, 4), steps=1, output_dt=0.1)
    msg = deserialize_message(raw, PredictedAgents)
    assert msg.agents == [] and msg.header.stamp.sec == 3
    # odd frame id lengths change the header padding before the first float64
    pred = Predictor(PredictorConfig(method='cv'))
    objs = np.zeros(2, OBJECT_DTYPE)
    objs['id'] = [7, 3]
    objs['x'] = [1e6 + 0.123456789, 2.0]
    objs['vx'] = 10.0
    objs['length'], objs['width'] = 4.5, 1.8  # a 0 x 0 m object is rejected by the gates
    for fid in ('m', 'ma', 'map', 'mapx', 'odom_frame_x'):
        out = pred.step(Frame(1.0, objs, fid))
        raw = typed.encode_predicted_agents(out, pred.last_agents, objs, header_stamp=(1, 0), steps=50, output_dt=0.1,
                                            fallback_off_map=False)
        msg = deserialize_message(raw, PredictedAgents)
        assert msg.header.frame_id == fid and [a.state.id for a in msg.agents] == [3, 7]
        assert msg.agents[1].state.x == 1e6 + 0.123456789 and not msg.agents[1].state.off_map
        pred.reset()


@pytest.mark.ros
def test_predicted_agents_read_by_rosbags_from_the_msg_text():
    """A consumer without flash_msgs installed decodes the bytes from the .msg text (as bags do)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    typed.register(store)
    pred = Predictor(PredictorConfig(method='cv'))
    objs = np.zeros(3, OBJECT_DTYPE)
    objs['id'], objs['x'], objs['vx'] = [1, 2, 3], [0.0, 10.0, 20.0], 5.0
    objs['length'], objs['width'] = 4.5, 1.8  # a 0 x 0 m object is rejected by the gates
    out = pred.step(Frame(2.0, objs))
    raw = typed.encode_predicted_agents(out, pred.last_agents, objs, header_stamp=(2, 0), steps=50, output_dt=0.1)
    msg = store.deserialize_cdr(raw, typed.PREDICTED_AGENTS)
    assert [a.state.id for a in msg.agents] == [1, 2, 3]
    assert abs(msg.agents[2].modes[0].points[-1].x - (20.0 + 5.0 * 5.0)) < 1e-3


@pytest.mark.ros
def test_autoware_types_come_from_the_installed_package():
    """rosbags registers exactly the installed package's messages, and reads the same constants as rclpy."""
    from ament_index_python.packages import get_package_share_directory
    from autoware_perception_msgs.msg import ObjectClassification, Shape, TrackedObjectKinematics
    from rosbags.typesys import Stores, get_typestore

    from flash_ros.ros import interfaces

    share = Path(get_package_share_directory(autoware.PKG))
    assert interfaces.msg_folder(autoware.PKG) == share / 'msg'
    store = get_typestore(Stores.ROS2_JAZZY)
    autoware.register(store)
    assert {n for n in store.types if n.startswith(autoware.PKG)} == {f'{autoware.PKG}/msg/{p.stem}'
                                                                      for p in (share / 'msg').glob('*.msg')}
    for name, owner in autoware.CONSTANT_OWNERS.items():
        cls = {'ObjectClassification': ObjectClassification, 'Shape': Shape,
               'TrackedObjectKinematics': TrackedObjectKinematics}[owner]
        assert getattr(autoware, name) == getattr(cls, name), name


@pytest.mark.ros
def test_autoware_writers_are_byte_exact_with_the_real_typesupport():
    """rclpy (Autoware's generated C typesupport) reads our bytes and writes as many back; rosbags (its own
    serializer, from the installed .msg files) writes the very same bytes back (rclpy's padding is not zeroed)."""
    from autoware_perception_msgs.msg import PredictedObjects, TrackedObjects
    from rclpy.serialization import deserialize_message, serialize_message

    store = autoware.typestore()

    def same_bytes(raw: bytes, msgtype: str, cls) -> object:
        msg = deserialize_message(raw, cls)
        assert len(serialize_message(msg)) == len(raw) + (-len(raw) % 4)
        assert bytes(store.serialize_cdr(store.deserialize_cdr(raw, msgtype), msgtype)) == raw
        return msg

    objs = np.zeros(4, OBJECT_DTYPE)
    objs['id'], objs['x'], objs['y'], objs['vx'] = [3, 9, 4, 12], [1e5, 2e5, 3.5, 4.0], [1.0, -2.0, 3.0, 4.0], 7.0
    objs['yaw'], objs['class'], objs['length'], objs['width'] = [0.1, 2.0, -1.0, 3.0], [2, 3, 1, 0], 4.5, 1.8
    for frame_id in ('map', 'odom_frame'):  # two header lengths: the objects start at two alignments
        raw = autoware.encode_tracked_objects(Frame(7.25, objs, frame_id))
        msg = same_bytes(raw, autoware.TRACKED_OBJECTS, TrackedObjects)
        assert [o.kinematics.pose_with_covariance.pose.position.x for o in msg.objects] == objs['x'].tolist()
        ids, extras = autoware.UuidIds(drop_after=1.0, embedded_ids=True), autoware.Extras()
        frame = autoware.decode_tracked(raw, ids, extras=extras)
        assert frame.objects['id'].tolist() == [3, 9, 4]  # in input order; the unknown-class object (12) is dropped
        pred = Predictor(PredictorConfig(method='cv')).step(frame)
        for ex in (extras, None):
            out = autoware.encode_predicted_objects(pred, frame.objects, ids, header_stamp=(7, 250_000_000),
                                                    steps=50, output_dt=0.1, extras=ex)
            back = same_bytes(out, autoware.PREDICTED_OBJECTS, PredictedObjects)
            assert [len(o.kinematics.predicted_paths[0].path) for o in back.objects] == [51, 51, 51]


@pytest.mark.ros
def test_a_long_prediction_is_not_cut():
    """PredictedPath.path is unbounded in Autoware's package: 150 steps give 151 poses (flash_ros once cut at 100)."""
    from autoware_perception_msgs.msg import PredictedObjects
    from rclpy.serialization import deserialize_message

    from flash_ros.frame import PREDICTION_DTYPE, Predictions

    k = 150
    objs = np.zeros(2, OBJECT_DTYPE)
    objs['id'], objs['x'], objs['vx'], objs['class'] = [1, 2], [0.0, 30.0], 10.0, 2
    table = np.zeros(2 * k, PREDICTION_DTYPE)
    table['id'], table['goal'], table['probability'] = np.repeat([1, 2], k), 7, 1.0
    table['t'] = np.tile(np.arange(1, k + 1) * 0.1, 2)
    table['x'] = np.repeat(objs['x'], k) + 10.0 * table['t']
    out = autoware.encode_predicted_objects(Predictions(1.0, table, 'map'), objs, autoware.UuidIds(drop_after=1.0),
                                            header_stamp=(1, 0), steps=k, output_dt=0.1)
    msg = deserialize_message(out, PredictedObjects)
    assert [len(o.kinematics.predicted_paths[0].path) for o in msg.objects] == [k + 1, k + 1]
    assert msg.objects[1].kinematics.predicted_paths[0].path[-1].position.x == pytest.approx(30.0 + 150.0, abs=1e-3)


@pytest.mark.ros
def test_quaternion_yaw_and_heading_fallbacks():
    yaw = np.array([0.3, -2.0, 3.0])
    q = np.stack([np.zeros(3), np.zeros(3), np.sin(yaw / 2), np.cos(yaw / 2)])
    assert np.allclose(autoware.quaternion_yaw(*q), yaw)
    vx, vy = np.array([0.0, 10.0, -10.0]), np.array([5.0, 0.0, 0.0])
    out = autoware.heading(yaw, vx, vy, [autoware.UNAVAILABLE, autoware.AVAILABLE, autoware.SIGN_UNKNOWN])
    assert np.allclose(out, [np.pi / 2, -2.0, 3.0])  # unavailable: velocity heading; sign agrees: kept
    flipped = autoware.heading([0.1], [-10.0], [0.0], [autoware.SIGN_UNKNOWN])
    assert np.allclose(np.cos(flipped - (0.1 + np.pi)), 1.0)
    slow = autoware.heading([0.7], [0.1], [0.1], [autoware.UNAVAILABLE])  # too slow for a heading: keep the yaw
    assert np.allclose(slow, 0.7)


def test_twist_rotated_into_the_map_frame():
    vx, vy = autoware.twist_to_map([10.0, 10.0], [0.0, 1.0], [np.pi / 2, 0.0])
    assert np.allclose(vx, [0.0, 10.0]) and np.allclose(vy, [10.0, 1.0])


@pytest.mark.ros
def test_shape_and_class_conversions():
    length, width = autoware.shape_size([0, 1, 2, 0], [4.5, 0.8, 0.0, -1.0], [1.9, 0.0, 0.0, 2.0],
                                        [[0, 0], [0, 0], [12.0, 2.5], [0, 0]])
    assert np.allclose(length, [4.5, 0.8, 12.0, 4.6]) and np.allclose(width, [1.9, 0.8, 2.5, 1.8])
    from autoware_perception_msgs.msg import ObjectClassification as OC

    labels = [OC.UNKNOWN, OC.CAR, OC.TRUCK, OC.BUS, OC.TRAILER, OC.MOTORCYCLE, OC.BICYCLE, OC.PEDESTRIAN, OC.ANIMAL,
              OC.HAZARD, OC.OVER_DRIVABLE, OC.UNDER_DRIVABLE, OC.UNDER_DRIVABLE + 1]  # the last: not defined
    assert autoware.classify(labels).tolist() == [-1, ObjectClass.CAR, ObjectClass.TRUCK, ObjectClass.TRUCK,
                                                  ObjectClass.TRUCK, ObjectClass.MOTORCYCLE, ObjectClass.MOTORCYCLE,
                                                  -1, -1, -1, -1, -1, -1]


def test_uuid_ids_are_stable_and_evicted_after_drop_after():
    ids = autoware.UuidIds(drop_after=1.0)
    a, b, c = bytes(range(16)), bytes(16), b'\xff' * 16
    first = ids.assign([a, b], 10.0)
    assert first.tolist() == [1, 2] and ids.assign([b, a], 10.1).tolist() == [2, 1]
    assert ids.assign([c], 11.05).tolist() == [3]  # a and b last seen at 10.1: still kept
    assert ids.assign([c], 11.2).tolist() == [3] and ids.ids == {c: 3}  # evicted 1.1 s after last seen
    assert ids.assign([a], 11.3).tolist() == [4]  # a new id, the old one is not reused
    assert ids.uuid(4) == a and ids.uuid(77) == (77).to_bytes(4, 'little') + bytes(12)


def _tracked(store, objects, stamp=(100, 0), frame_id='map'):
    T = store.types
    P = autoware.PKG + '/msg/'
    out = []
    for o in objects:
        yaw = o.get('yaw', 0.0)
        pose = T['geometry_msgs/msg/Pose'](
            position=T['geometry_msgs/msg/Point'](x=o['x'], y=o['y'], z=0.0),
            orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=np.sin(yaw / 2), w=np.cos(yaw / 2)))
        vec = T['geometry_msgs/msg/Vector3']
        twist = T['geometry_msgs/msg/TwistWithCovariance'](
            twist=T['geometry_msgs/msg/Twist'](linear=vec(x=o.get('v', 10.0), y=0.0, z=0.0),
                                               angular=vec(x=0.0, y=0.0, z=0.0)), covariance=np.full(36, 0.5))
        accel = T['geometry_msgs/msg/AccelWithCovariance'](
            accel=T['geometry_msgs/msg/Accel'](linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36))
        kin = T[P + 'TrackedObjectKinematics'](
            pose_with_covariance=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=np.eye(6).ravel()),
            orientation_availability=o.get('avail', autoware.AVAILABLE), twist_with_covariance=twist,
            acceleration_with_covariance=accel, is_stationary=False)
        shape = T[P + 'Shape'](type=autoware.BOUNDING_BOX, footprint=T['geometry_msgs/msg/Polygon'](points=[]),
                               dimensions=vec(x=o.get('length', 4.4), y=1.9, z=1.5))
        out.append(T[P + 'TrackedObject'](
            object_id=T['unique_identifier_msgs/msg/UUID'](uuid=np.frombuffer(o['uuid'], np.uint8)),
            existence_probability=0.9,
            classification=[T[P + 'ObjectClassification'](label=o.get('label', autoware.CAR), probability=1.0)],
            kinematics=kin, shape=shape))
    head = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=stamp[0], nanosec=stamp[1]),
                                    frame_id=frame_id)
    return store.serialize_cdr(T[autoware.TRACKED_OBJECTS](header=head, objects=out), autoware.TRACKED_OBJECTS)


@pytest.mark.ros
def test_tracked_objects_to_frame_and_predicted_objects_back():
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    autoware.register(store)
    uuids = [bytes([i]) * 16 for i in range(1, 5)]
    raw = _tracked(store, [dict(uuid=uuids[0], x=100.0, y=-5.0, yaw=0.2),
                           dict(uuid=uuids[1], x=120.0, y=-5.0, label=autoware.PEDESTRIAN),
                           dict(uuid=uuids[2], x=140.0, y=-8.0, label=autoware.BUS, length=12.0),
                           dict(uuid=uuids[3], x=160.0, y=-8.0, label=autoware.BICYCLE, avail=autoware.UNAVAILABLE)])
    ids, extras, stats = autoware.UuidIds(drop_after=1.0), autoware.Extras(), {}
    frame = autoware.decode_tracked(raw, ids, stats=stats, extras=extras)
    assert stats == {'received': 4, 'not_predicted': 1, 'nonfinite': 0, 'duplicates': 0, 'rejected': 1}
    assert frame.stamp == 100.0 and frame.frame_id == 'map'
    o = frame.objects
    assert o['id'].tolist() == [1, 3, 4]
    assert o['class'].tolist() == [ObjectClass.CAR, ObjectClass.TRUCK, ObjectClass.MOTORCYCLE]
    assert np.allclose(o['yaw'], [0.2, 0.0, 0.0], atol=1e-6) and o['length'][1] == np.float32(12.0)
    assert np.allclose(o['vx'][0], 10 * np.cos(0.2)) and np.allclose(o['vy'][0], 10 * np.sin(0.2))
    pred = Predictor(PredictorConfig(method='cv'))
    out = pred.step(frame)
    raw_out = autoware.encode_predicted_objects(out, frame.objects, ids, header_stamp=(100, 0), steps=50,
                                                output_dt=0.1, extras=extras)
    msg = store.deserialize_cdr(raw_out, autoware.PREDICTED_OBJECTS)
    assert [bytes(m.object_id.uuid) for m in msg.objects] == [uuids[0], uuids[2], uuids[3]]
    first = msg.objects[0]
    assert first.existence_probability == pytest.approx(0.9) and first.classification[0].label == autoware.CAR
    assert np.array_equal(first.kinematics.initial_twist_with_covariance.covariance, np.full(36, 0.5))
    (path,) = first.kinematics.predicted_paths
    assert path.confidence == pytest.approx(1.0) and (path.time_step.sec, path.time_step.nanosec) == (0, 100_000_000)
    assert len(path.path) == 51 and path.path[0].position.x == 100.0  # starts at the current pose
    rows = out.table[out.table['id'] == 1]
    assert [p.position.x for p in path.path[1:]] == rows['x'].tolist()
    assert msg.objects[1].shape.dimensions.x == pytest.approx(12.0)


def test_diagnostics_levels_follow_the_documented_thresholds():
    def levels(**kw):
        w = diagnostics.Window(**kw)
        return {s.name: s.level for s in diagnostics.grade(w)}

    ok = dict(processing_ms=[20.0, 30.0], age_ms=[50.0, 60.0], stamps=[0.0, 0.1, 0.2], arrived=3, received=3,
              agents=300, off_map=3)
    assert set(levels(**ok).values()) == {diagnostics.OK}
    assert levels(**{**ok, 'processing_ms': [60.0]})['processing time'] == diagnostics.WARN
    assert levels(**{**ok, 'processing_ms': [120.0]})['processing time'] == diagnostics.ERROR
    assert levels(**{**ok, 'age_ms': [500.0]})['input age'] == diagnostics.WARN
    assert levels(**{**ok, 'age_ms': [1500.0]})['input age'] == diagnostics.ERROR
    assert levels(**{**ok, 'arrived': 0})['input'] == diagnostics.WARN
    assert levels(**{**ok, 'rejected': Counter(frame_id=1)})['rejected frames'] == diagnostics.WARN
    assert levels(**{**ok, 'rejected': Counter(frame_id=3)})['rejected frames'] == diagnostics.ERROR
    assert levels(**{**ok, 'off_map': 60})['agents off the map'] == diagnostics.WARN
    assert levels(**{**ok, 'off_map': 300})['agents off the map'] == diagnostics.ERROR
    assert levels(**{**ok, 'dropped': 1, 'arrived': 4})['queue drops'] == diagnostics.WARN
    assert levels(**{**ok, 'dropped': 3, 'arrived': 5})['queue drops'] == diagnostics.ERROR
    # the cycle comes from the input stamps: 60 ms is fine at 5 Hz
    assert levels(**{**ok, 'processing_ms': [60.0], 'stamps': [0.0, 0.2, 0.4]})['processing time'] == diagnostics.OK


def test_inbox_latest_keeps_the_newest_and_counts():
    from flash_ros.ros.node import Inbox

    box = Inbox('latest')
    for i in range(5):
        box.put(bytes([i]))
    assert box.get(0.0) == bytes([4]) and box.get(0.0) is None
    assert (box.dropped, box.arrived) == (4, 5)
    every = Inbox('all')
    for i in range(5):
        every.put(bytes([i]))
    assert [every.get(0.0) for _ in range(5)] == [bytes([i]) for i in range(5)] and every.dropped == 0


@pytest.mark.ros
def test_tracked_objects_decode_exact_and_padded():
    objs = np.zeros(3, OBJECT_DTYPE)
    objs['id'], objs['x'], objs['y'] = [5, 6, 7], [4.2e6 + 0.001, 1.0, 2.0], [3.7e5, 0.0, -1.0]
    objs['class'] = [2, 3, 1]
    raw = typed.encode_tracked_objects(Frame(12.5, objs, 'map'))
    for data in (raw, raw + b'\0' * (-len(raw) % 4)):  # as written, and as DDS delivers it
        back = typed.decode_tracked_objects(data)
        assert np.array_equal(back.objects, objs) and back.stamp == 12.5
    with pytest.raises(codec.CodecError):
        typed.decode_tracked_objects(raw + b'\0' * 8)
    with pytest.raises(codec.CodecError):
        typed.decode_tracked_objects(raw[:-1])
    from flash_msgs.msg import TrackedObjects
    from rclpy.serialization import deserialize_message, serialize_message

    msg = deserialize_message(raw, TrackedObjects)
    assert [o.id for o in msg.objects] == [5, 6, 7] and msg.objects[0].x == 4.2e6 + 0.001
    assert np.array_equal(typed.decode_tracked_objects(serialize_message(msg)).objects, objs)


def test_inbox_holds_the_callback_only_for_a_frame_an_idle_main_thread_takes(monkeypatch):
    import threading

    import flash_ros.ros.node as node_mod
    from flash_ros.ros.node import HOLD_MIN_IDLE, Inbox

    box = Inbox('latest')
    assert box.put(b'a') is False  # the main thread is not waiting: queued, no hold
    assert box.get(0.0) == b'a'
    got: list[bytes | None] = []
    main = threading.Thread(target=lambda: got.append(box.get(30.0)))
    main.start()
    deadline = time.monotonic() + 30.0
    while box._idle_since is None and time.monotonic() < deadline:  # until the main thread waits in get
        time.sleep(0.001)
    time.sleep(HOLD_MIN_IDLE * 2)
    assert box.put(b'b') is True
    main.join(30.0)
    assert got == [b'b']
    assert box.hold(0.01) is False  # not answered yet: the callback would still wait
    box.served()
    assert box.hold(0.0) is True
    # a main thread that has only just come back for more is behind its input: no hold
    monkeypatch.setattr(node_mod, 'HOLD_MIN_IDLE', 3600.0)
    assert box.get(0.0) is None
    assert box.put(b'c') is False
    # policy all never holds
    monkeypatch.setattr(node_mod, 'HOLD_MIN_IDLE', 0.0)
    every = Inbox('all')
    assert every.get(0.0) is None
    assert every.put(b'd') is False


@pytest.mark.ros
def test_writers_are_compiled_at_warm_up_not_in_a_frame(predicted):
    typed.warm_kernels()
    compiled = len(typed._place.signatures)
    assert compiled >= 1
    pred, state, objs = predicted[:3]
    k = typed.steps_of(pred.table)
    typed.encode_predicted_agents(pred, state, objs, header_stamp=(1, 0), steps=k, output_dt=0.1)
    assert len(typed._place.signatures) == compiled
    autoware.warm_kernels()
    compiled = len(autoware._half_turn.signatures)
    assert compiled >= 1
    autoware.encode_predicted_objects(pred, objs, autoware.UuidIds(drop_after=1.0), header_stamp=(1, 0), steps=k,
                                      output_dt=0.1)
    assert len(autoware._half_turn.signatures) == compiled


def _real_tracked(n: int, *, n_cls: int = 1, n_points: int = 0, seed: int = 0, mixed: bool = False) -> bytes:
    """A TrackedObjects of the real package (its rclpy types, serialized by rclpy): random poses, twists,
    covariances, classes and shapes; object 3 is a pedestrian, object 5 has a NaN x, object 7 repeats object 1's
    UUID; with `mixed`, object 0 has one more footprint point than the others."""
    from autoware_perception_msgs.msg import ObjectClassification, Shape, TrackedObject, TrackedObjects
    from geometry_msgs.msg import Point32
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(seed)
    msg = TrackedObjects()
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = 1234, 500_000_000, 'map'
    labels = [autoware.CAR, autoware.TRUCK, autoware.BUS, autoware.MOTORCYCLE, autoware.BICYCLE]
    for i in range(n):
        o = TrackedObject()
        o.object_id.uuid = (rng.integers(0, 256, 16) if i != 7 else msg.objects[1].object_id.uuid).astype(np.uint8)
        o.existence_probability = float(rng.uniform(0.5, 1.0))
        o.classification = [ObjectClassification(label=autoware.PEDESTRIAN if i == 3 else int(rng.choice(labels)),
                                                 probability=float(p)) for p in rng.uniform(0.1, 1.0, n_cls)]
        k = o.kinematics
        p = k.pose_with_covariance.pose
        p.position.x, p.position.y, p.position.z = (float('nan') if i == 5 else float(rng.uniform(0, 500)),
                                                    float(rng.uniform(-50, 50)), float(rng.uniform(-1, 1)))
        yaw = float(rng.uniform(-np.pi, np.pi))
        p.orientation.z, p.orientation.w = np.sin(yaw / 2), np.cos(yaw / 2)
        k.pose_with_covariance.covariance = rng.normal(size=36)
        k.orientation_availability = int(rng.integers(0, 3))
        t = k.twist_with_covariance
        t.twist.linear.x, t.twist.linear.y, t.twist.angular.z = (float(v) for v in rng.normal(10, 3, 3))
        t.covariance = rng.normal(size=36)
        a = k.acceleration_with_covariance
        a.accel.linear.x, a.accel.angular.z = float(rng.normal()), float(rng.normal())
        a.covariance = rng.normal(size=36)
        pts = n_points + (1 if mixed and i == 0 else 0)
        o.shape.type = Shape.POLYGON if pts else int(rng.choice([Shape.BOUNDING_BOX, Shape.CYLINDER]))
        o.shape.footprint.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in rng.normal(0, 2, (pts, 2))]
        o.shape.dimensions.x, o.shape.dimensions.y, o.shape.dimensions.z = (float(v) for v in rng.uniform(1, 10, 3))
        msg.objects.append(o)
    return serialize_message(msg)


def _generic(raw: bytes, stats: dict, extras: autoware.Extras):
    msg = codec.TYPESTORE.deserialize_cdr(raw, autoware.TRACKED_OBJECTS)
    with np.errstate(all='ignore'):
        return autoware.tracked_to_frame(msg, autoware.UuidIds(drop_after=1.0), stats=stats, extras=extras)


@pytest.mark.ros
@pytest.mark.parametrize('n_cls, n_points, mixed', [(1, 0, False), (2, 4, False), (0, 0, False), (3, 5, True)])
def test_tracked_objects_read_as_records_equal_the_generic_decoder(n_cls, n_points, mixed):
    """Real Autoware messages whose objects share a layout are read as records (`_tracked_fast`, 5x faster):
    the same rows, stamp, frame id, counts and extras (every value) as rosbags' objects through
    `tracked_to_frame`; a message of mixed layouts is left to the generic decoder, with the same result."""
    autoware.register(codec.TYPESTORE)
    raw = _real_tracked(40, n_cls=n_cls, n_points=n_points, seed=n_cls + n_points, mixed=mixed)
    want_stats, want_extras = {}, autoware.Extras()
    want = _generic(raw, want_stats, want_extras)
    fast_stats, fast_extras = {}, autoware.Extras()
    fast = autoware._tracked_fast(raw, autoware.UuidIds(drop_after=1.0), fast_stats, fast_extras, 'test')
    assert (fast is None) == mixed
    got_stats, got_extras = {}, autoware.Extras()
    got = autoware.decode_tracked(raw, autoware.UuidIds(drop_after=1.0), stats=got_stats, extras=got_extras)
    assert want_stats['not_predicted'] >= 1 and want_stats['nonfinite'] == 1 and want_stats['duplicates'] == 1 \
        or n_cls == 0
    for frame, stats, extras in [(got, got_stats, got_extras)] + ([] if mixed else [(fast, fast_stats, fast_extras)]):
        assert frame.objects.tobytes() == want.objects.tobytes() and frame.objects.size == want.objects.size
        assert (frame.stamp, frame.frame_id) == (want.stamp, want.frame_id) and stats == want_stats
        assert len(extras) == want.objects.size and np.all(np.diff(extras.ids.astype(np.int64)) > 0)
        for name in (f.name for f in dataclasses.fields(autoware.Extras)):
            x, y = getattr(extras, name), getattr(want_extras, name)
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), name
    assert want.objects.size > 0 or n_cls == 0


@pytest.mark.ros
@pytest.mark.parametrize('n_cls, n_points, mixed', [(2, 4, False), (3, 5, True)])
def test_predicted_objects_carry_each_input_objects_extras_by_uuid(n_cls, n_points, mixed):
    """Every PredictedObject (read by rclpy) carries its own TrackedObject's existence, classifications, shape,
    pose covariance, twist and acceleration, matched by UUID: on records (one layout) and on the generic path."""
    from autoware_perception_msgs.msg import PredictedObjects, TrackedObjects
    from rclpy.serialization import deserialize_message

    raw = _real_tracked(40, n_cls=n_cls, n_points=n_points, seed=7, mixed=mixed)
    ids, extras = autoware.UuidIds(drop_after=1.0), autoware.Extras()
    frame = autoware.decode_tracked(raw, ids, extras=extras)
    out = autoware.encode_predicted_objects(Predictor(PredictorConfig(method='cv')).step(frame), frame.objects, ids,
                                            header_stamp=(1234, 500_000_000), steps=50, output_dt=0.1, extras=extras)
    inputs = {}
    for o in deserialize_message(raw, TrackedObjects).objects:
        inputs.setdefault(bytes(o.object_id.uuid), o)  # a repeated UUID: the first object is the one kept
    back = deserialize_message(out, PredictedObjects).objects
    assert len(back) == frame.objects.size > 30
    for p in back:
        o = inputs[bytes(p.object_id.uuid)]
        assert p.existence_probability == o.existence_probability
        assert [(c.label, c.probability) for c in p.classification] == [(c.label, c.probability)
                                                                      for c in o.classification]
        assert (p.shape.type, p.shape.dimensions, p.shape.footprint.points) == (o.shape.type, o.shape.dimensions,
                                                                                 o.shape.footprint.points)
        pk, ok = p.kinematics, o.kinematics
        assert np.array_equal(pk.initial_pose_with_covariance.covariance, ok.pose_with_covariance.covariance)
        assert pk.initial_twist_with_covariance == ok.twist_with_covariance
        assert pk.initial_acceleration_with_covariance == ok.acceleration_with_covariance
