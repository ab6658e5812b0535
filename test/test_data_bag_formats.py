"""ngsim_to_bag --format table | flash | autoware: typed bags read back by rosbags and mcap, replayed and evaluated.

Data: the real NGSIM I-80 scene (../shared/ngsim, 200 vehicles, 101 frames). rosbags reads the
typed messages with the types registered from the installed packages' .msg files (flash_msgs and
Autoware's real autoware_perception_msgs, built by `make build`); rclpy reads them with the
packages' own classes; `mcap` decodes them from the schemas embedded in the file.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from node_support import INPUT, PREDICTIONS, NodeProcess, installed
from rosbags.typesys import Stores, get_typestore

from flash_ros.cli import ngsim_to_bag
from flash_ros.config import PredictorConfig
from flash_ros.evaluation.evaluator import scene_from_bag
from flash_ros.frame import ObjectClass
from flash_ros.predictor import Predictor
from flash_ros.ros import autoware, typed
from flash_ros.ros import bag as bagio

pytestmark = pytest.mark.ros

I80_SCENE = 'i80/i80_0400-0415_scene_200veh_10s.csv.gz'
FORMATS = ('table', 'flash', 'autoware')


@pytest.fixture(scope='module')
def bags(shared_ngsim, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp('formats')
    out = {}
    for fmt in FORMATS:
        out[fmt] = root / fmt
        assert ngsim_to_bag.main(['--site', 'i80', '--no-progress', '--format', fmt, '-o', str(out[fmt]),
                                  str(shared_ngsim / I80_SCENE)]) == 0
    return out


def test_every_format_decodes_to_the_same_frames(bags):
    table = list(bagio.read_frames(bags['table']))
    assert len(table) == 101
    for fmt in ('flash', 'autoware'):
        assert bagio.topics(bags[fmt])['/objects'][0] == bagio.FORMATS[fmt]
        assert bagio.read_metadata(bags[fmt])['format'] == fmt
        got = list(bagio.read_frames(bags[fmt]))
        assert len(got) == len(table)
        for a, b in zip(table, got, strict=True):
            assert a.stamp == b.stamp and a.frame_id == b.frame_id
            for name in ('id', 'x', 'y', 'length', 'width', 'class'):
                assert np.array_equal(a.objects[name], b.objects[name]), (fmt, name)
            for name in ('yaw', 'vx', 'vy'):  # autoware: quaternion and object-frame twist, float64 round trip
                np.testing.assert_allclose(b.objects[name], a.objects[name], atol=2e-6, err_msg=f'{fmt} {name}')


def test_rosbags_reads_typed_bags_from_the_msg_text(bags):
    store = get_typestore(Stores.ROS2_JAZZY)
    typed.register(store)
    autoware.register(store)
    for fmt, count_field in (('flash', 'objects'), ('autoware', 'objects')):
        msgs = list(bagio.read_raw(bags[fmt], ['/objects']))
        first = store.deserialize_cdr(msgs[0].data, bagio.FORMATS[fmt])
        assert len(getattr(first, count_field)) == 200 and first.header.frame_id == 'map'
    frame = next(bagio.read_frames(bags['table']))
    o = store.deserialize_cdr(next(bagio.read_raw(bags['autoware'], ['/objects'])).data, bagio.FORMATS['autoware'])
    obj = o.objects[0]
    assert obj.kinematics.pose_with_covariance.pose.position.x == frame.objects['x'][0]
    assert int.from_bytes(bytes(obj.object_id.uuid[:4]), 'little') == frame.objects['id'][0]
    assert obj.classification[0].label == autoware.CAR


def test_autoware_bag_reads_back_with_the_real_class(bags):
    from autoware_perception_msgs.msg import ObjectClassification, TrackedObjectKinematics, TrackedObjects
    from node_support import autoware_env
    from rclpy.serialization import deserialize_message

    autoware_env()  # the real package, version checked
    frames = list(bagio.read_frames(bags['table']))
    msgs = list(bagio.read_raw(bags['autoware'], ['/objects']))
    assert len(msgs) == len(frames) == 101
    for raw, frame in zip(msgs[::25], frames[::25], strict=True):
        msg = deserialize_message(bytes(raw.data), TrackedObjects)
        sec, nsec = divmod(bagio_ns(frame.stamp), 1_000_000_000)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (sec, nsec, 'map')
        assert [o.kinematics.pose_with_covariance.pose.position.x for o in msg.objects] == frame.objects['x'].tolist()
        assert [int.from_bytes(bytes(o.object_id.uuid[:4]), 'little') for o in msg.objects] == \
            frame.objects['id'].tolist()
        assert {o.kinematics.orientation_availability for o in msg.objects} == {TrackedObjectKinematics.AVAILABLE}
        labels = [o.classification[0].label for o in msg.objects]
        want = {ObjectClass.MOTORCYCLE: ObjectClassification.MOTORCYCLE, ObjectClass.CAR: ObjectClassification.CAR,
                ObjectClass.TRUCK: ObjectClassification.TRUCK}
        assert labels == [want[int(c)] for c in frame.objects['class']]
        yaw = [2 * np.arctan2(o.kinematics.pose_with_covariance.pose.orientation.z,
                              o.kinematics.pose_with_covariance.pose.orientation.w) for o in msg.objects]
        np.testing.assert_allclose(np.angle(np.exp(1j * np.array(yaw))), frame.objects['yaw'], atol=1e-6)
        assert [o.shape.dimensions.x for o in msg.objects] == frame.objects['length'].tolist()


def bagio_ns(stamp: float) -> int:
    from flash_ros.ros.codec import stamp_to_ns

    return stamp_to_ns(stamp)


def test_mcap_decodes_typed_bags_from_the_embedded_schemas(bags):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    frame = next(bagio.read_frames(bags['table']))
    for fmt in ('flash', 'autoware'):
        (path,) = bags[fmt].glob('*.mcap')
        with open(path, 'rb') as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            decoded = list(reader.iter_decoded_messages(topics=['/objects']))
        assert len(decoded) == 101
        schema, _channel, _message, msg = decoded[0]
        assert schema.name == bagio.FORMATS[fmt]
        xs = [o.x for o in msg.objects] if fmt == 'flash' else \
            [o.kinematics.pose_with_covariance.pose.position.x for o in msg.objects]
        assert xs == frame.objects['x'].tolist()


def test_evaluate_reads_every_format_and_flash_predictions(bags, tmp_path):
    scenes = {fmt: scene_from_bag(bags[fmt]) for fmt in FORMATS}
    assert len({len(s.frames) for s in scenes.values()}) == 1
    assert np.array_equal(scenes['table'].rows, scenes['autoware'].rows)
    # a recording of the node's flash_msgs output is read back as the prediction table
    frames = list(bagio.read_frames(bags['flash']))[:5]
    pred = Predictor(PredictorConfig(site='i80'))
    out = bagio.BagWriter(tmp_path / 'rec')
    bagio.register_types()
    want = []
    with out as w:
        w.add_topic('/predictor/output/objects', bagio.FLASH_PREDICTIONS)
        for f in frames:
            p = pred.step(f)
            want.append(p.table)
            ns = int(round(f.stamp * 1e9))
            w.write('/predictor/output/objects', ns, typed.encode_predicted_agents(
                p, pred.last_agents, f.objects, header_stamp=(ns // 10**9, ns % 10**9), steps=50, output_dt=0.1))
    got = list(bagio.read_predictions(tmp_path / 'rec', '/predictor/output/objects'))
    for a, b in zip(want, got, strict=True):
        assert np.array_equal(a, b.table)


def test_replay_plays_a_flash_bag_into_the_node(bags, tmp_path):
    from node_support import Probe

    n = len(list(bagio.read_raw(bags['flash'], ['/objects'])))
    node = NodeProcess(tmp_path, '-p', 'site:=i80', '-p', 'input_type:=flash', '-p', 'input_queue:=all',
                       '-p', 'qos_depth:=200')
    probe = None
    try:
        node.wait_ready()
        probe = Probe()  # its input publisher is a PointCloud2: only the outputs and counters are used here
        probe.wait_for(lambda: probe.node.count_publishers(PREDICTIONS) > 0 and probe.counters, 30, 'the node')
        time.sleep(0.5)
        cmd = [str(installed('replay')), str(bags['flash']), '--rate', '4', '--topics', '/objects',
               '--topic-remap', f'/objects:={INPUT}', '--wait-for-subscribers', '1', '--wait-timeout', '60',
               '--ack-timeout', '60']
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=os.environ.copy())
        assert done.returncode == 0, done.stderr
        probe.wait_for(lambda: len(probe.predictions) >= n, 120.0, f'{n} predictions')
        time.sleep(0.3)
        assert probe.counters['answered'] == n and probe.counters['rejected'] == 0
    finally:
        if probe is not None:
            probe.close()
        node.close()
