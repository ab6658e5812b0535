"""An Autoware-side peer for test_node_autoware.py (run as a script with the stand-in package on the path).

Publishes autoware_perception_msgs/TrackedObjects built with the generated rclpy classes from
the frames of a bag (UUIDs derived from the ids, yaw as a quaternion, the map-frame velocity
turned into the object frame), one at a time, and waits for the node's PredictedObjects and
flash_msgs/PredictedAgents of each. Prints one JSON document with what it received.

    python autoware_peer.py BAG N_FRAMES N_AGENTS
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np
import rclpy
from autoware_perception_msgs.msg import (
    ObjectClassification,
    PredictedObjects,
    Shape,
    TrackedObject,
    TrackedObjectKinematics,
    TrackedObjects,
)
from flash_msgs.msg import PredictedAgents
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions

from flash_ros.data import bag as bagio

INPUT = '/predictor/input/objects'
PREDICTED = '/predictor/output/predicted_objects'
OBJECTS = '/predictor/output/objects'
#: One pedestrian per frame, which the node must count and not predict.
PEDESTRIAN_UUID = bytes([0xEE]) * 16


def uuid_of(i: int) -> bytes:
    return int(i).to_bytes(4, 'little') * 4


def tracked(frame) -> TrackedObjects:
    msg = TrackedObjects()
    sec, nsec = divmod(int(round(frame.stamp * 1e6)) * 1000, 1_000_000_000)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    msg.header.frame_id = 'map'
    rows = list(frame.objects) + [None]
    for row in rows:
        o = TrackedObject()
        k = TrackedObjectKinematics()
        if row is None:  # the pedestrian
            o.object_id.uuid = list(PEDESTRIAN_UUID)
            o.classification = [ObjectClassification(label=ObjectClassification.PEDESTRIAN, probability=1.0)]
            k.pose_with_covariance.pose.position.x = float(frame.objects['x'][0]) + 3.0
            k.pose_with_covariance.pose.orientation.w = 1.0
        else:
            yaw = float(row['yaw'])
            o.object_id.uuid = list(uuid_of(row['id']))
            o.existence_probability = 0.9
            o.classification = [ObjectClassification(label=ObjectClassification.CAR, probability=1.0)]
            p = k.pose_with_covariance.pose
            p.position.x, p.position.y = float(row['x']), float(row['y'])
            p.orientation.z, p.orientation.w = float(np.sin(yaw / 2)), float(np.cos(yaw / 2))
            k.orientation_availability = TrackedObjectKinematics.AVAILABLE
            c, s = np.cos(yaw), np.sin(yaw)  # map-frame velocity -> object frame
            k.twist_with_covariance.twist.linear.x = float(c * row['vx'] + s * row['vy'])
            k.twist_with_covariance.twist.linear.y = float(-s * row['vx'] + c * row['vy'])
            o.shape.type = Shape.BOUNDING_BOX
            o.shape.dimensions.x, o.shape.dimensions.y = float(row['length']), float(row['width'])
        o.kinematics = k
        msg.objects.append(o)
    return msg


def main(argv: list[str]) -> int:
    bag, n_frames, n_agents = argv[0], int(argv[1]), int(argv[2])
    frames = []
    for f in bagio.read_frames(bag):
        f.objects = f.objects[np.argsort(f.objects['id'])][:n_agents]
        frames.append(f)
        if len(frames) == n_frames:
            break
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('autoware_peer', context=ctx)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    lock = threading.Lock()
    got_pred: list[bytes] = []
    got_flash: list[bytes] = []
    pub = node.create_publisher(TrackedObjects, INPUT, qos)
    def keep(store):
        def cb(raw):
            with lock:
                store.append(raw)
        return cb

    node.create_subscription(PredictedObjects, PREDICTED, keep(got_pred), qos, raw=True)
    node.create_subscription(PredictedAgents, OBJECTS, keep(got_flash), qos, raw=True)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    end = time.monotonic() + 60
    while (pub.get_subscription_count() == 0 or node.count_publishers(PREDICTED) == 0
           or node.count_publishers(OBJECTS) == 0) and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(0.5)
    for i, f in enumerate(frames):
        pub.publish(tracked(f))
        end = time.monotonic() + 30
        while time.monotonic() < end:
            with lock:
                if len(got_pred) > i and len(got_flash) > i:
                    break
            time.sleep(0.005)
    report = {'sent': len(frames), 'predicted_objects': [], 'flash': []}
    for f, raw in zip(frames, got_pred, strict=False):
        msg = deserialize_message(raw, PredictedObjects)
        objs = []
        for o in msg.objects:
            paths = o.kinematics.predicted_paths
            objs.append({'uuid': bytes(o.object_id.uuid).hex(), 'n_paths': len(paths),
                         'confidence_sum': float(sum(p.confidence for p in paths)),
                         'confidences_sorted': [p.confidence for p in paths] == sorted(
                             (p.confidence for p in paths), reverse=True),
                         'poses': [len(p.path) for p in paths],
                         'start': [paths[0].path[0].position.x, paths[0].path[0].position.y] if paths else None,
                         'time_step_ns': [p.time_step.sec * 10**9 + p.time_step.nanosec for p in paths],
                         'label': o.classification[0].label if o.classification else -1})
        report['predicted_objects'].append({'stamp': [msg.header.stamp.sec, msg.header.stamp.nanosec],
                                            'frame_id': msg.header.frame_id, 'objects': objs,
                                            'sent_stamp': [int(x) for x in divmod(
                                                int(round(f.stamp * 1e6)) * 1000, 1_000_000_000)],
                                            'sent': {uuid_of(i).hex(): [float(x), float(y)]
                                                     for i, x, y in zip(f.objects['id'], f.objects['x'],
                                                                        f.objects['y'], strict=True)}})
    for raw in got_flash:
        msg = deserialize_message(raw, PredictedAgents)
        report['flash'].append({'stamp': [msg.header.stamp.sec, msg.header.stamp.nanosec],
                                'n_agents': len(msg.agents),
                                'cov_positive': all(p.cov_xx > 0 and p.cov_yy > 0 for a in msg.agents
                                                    for m in a.modes for p in m.points)})
    print(json.dumps(report))
    ex.shutdown(timeout_sec=1.0)
    spinner.join(timeout=2.0)  # before rclpy is shut down (else the C++ side may abort at exit)
    node.destroy_node()
    ctx.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
