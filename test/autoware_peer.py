"""An Autoware-side peer for the Autoware tests (a script; Autoware's real package sourced).

Publishes autoware_perception_msgs/TrackedObjects built with the package's rclpy classes from
the frames of a bag (UUIDs derived from the ids, yaw as a quaternion, the map-frame velocity
turned into the object frame; the first vehicle a BUS, the rest CARs; plus a PEDESTRIAN and an
ANIMAL, which are not predicted), one at a time, and waits for the node's PredictedObjects and
flash_msgs/PredictedAgents of each. Prints one JSON document with what it received, including
whether every PredictedPath is the flash_msgs mode of the same agent at the same times.

    python autoware_peer.py BAG N_FRAMES N_AGENTS [--input T] [--predicted T] [--objects T]
"""

from __future__ import annotations

import argparse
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

from flash_ros.ros import bag as bagio

#: One pedestrian and one animal per frame, which the node must count and not predict.
NOT_PREDICTED = {bytes([0xEE]) * 16: 'PEDESTRIAN', bytes([0xEF]) * 16: 'ANIMAL'}


def uuid_of(i: int) -> bytes:
    return int(i).to_bytes(4, 'little') * 4


def tracked(frame) -> TrackedObjects:
    msg = TrackedObjects()
    sec, nsec = divmod(int(round(frame.stamp * 1e6)) * 1000, 1_000_000_000)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
    msg.header.frame_id = 'map'
    rows = list(frame.objects) + list(NOT_PREDICTED.items())
    for i, row in enumerate(rows):
        o = TrackedObject()
        k = TrackedObjectKinematics()
        if isinstance(row, tuple):  # not a vehicle
            o.object_id.uuid = list(row[0])
            o.classification = [ObjectClassification(label=getattr(ObjectClassification, row[1]), probability=1.0)]
            k.pose_with_covariance.pose.position.x = float(frame.objects['x'][0]) + 3.0
            k.pose_with_covariance.pose.orientation.w = 1.0
        else:
            yaw = float(row['yaw'])
            o.object_id.uuid = list(uuid_of(row['id']))
            o.existence_probability = 0.9
            label = ObjectClassification.BUS if i == 0 else ObjectClassification.CAR
            o.classification = [ObjectClassification(label=label, probability=1.0)]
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


def paths_match(msg, flash) -> tuple[int, bool]:
    """(paths checked, every one equal) of PredictedObjects against the PredictedAgents of the same frame.

    The agent is found by its position (float64 on both); its modes and the object's paths are both
    most likely first: path[0] is the current pose, path[j] the mode's point j - 1, at j time steps."""
    agents = {(a.state.x, a.state.y): a for a in flash.agents}
    n, ok = 0, True
    for o in msg.objects:
        p0 = o.kinematics.initial_pose_with_covariance.pose.position
        agent = agents.get((p0.x, p0.y))
        paths = o.kinematics.predicted_paths
        if agent is None or len(agent.modes) != len(paths):
            return n, False
        for path, mode in zip(paths, agent.modes, strict=True):
            n += 1
            step = path.time_step.sec + path.time_step.nanosec * 1e-9
            ok &= (path.time_step == mode.time_step and abs(path.confidence - mode.probability) < 1e-7
                   and len(path.path) == len(mode.points) + 1
                   and (path.path[0].position.x, path.path[0].position.y) == (p0.x, p0.y)
                   and all((q.position.x, q.position.y) == (pt.x, pt.y) and abs(pt.t - (j + 1) * step) < 1e-5
                           for j, (q, pt) in enumerate(zip(path.path[1:], mode.points, strict=True))))
    return n, bool(ok)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('bag')
    ap.add_argument('n_frames', type=int)
    ap.add_argument('n_agents', type=int)
    ap.add_argument('--input', default='/predictor/input/objects')
    ap.add_argument('--predicted', default='/predictor/output/predicted_objects')
    ap.add_argument('--objects', default='/predictor/output/objects')
    args = ap.parse_args(argv)
    bag, n_frames, n_agents = args.bag, args.n_frames, args.n_agents
    INPUT, PREDICTED, OBJECTS = args.input, args.predicted, args.objects  # noqa: N806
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
    report = {'sent': len(frames), 'predicted_objects': [], 'flash': [],
              'labels': {'BUS': ObjectClassification.BUS, 'CAR': ObjectClassification.CAR}}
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
                                            'bus': uuid_of(f.objects['id'][0]).hex(),
                                            'sent': {uuid_of(i).hex(): [float(x), float(y)]
                                                     for i, x, y in zip(f.objects['id'], f.objects['x'],
                                                                        f.objects['y'], strict=True)}})
    for raw, raw_pred in zip(got_flash, got_pred, strict=False):
        msg = deserialize_message(raw, PredictedAgents)
        checked, same = paths_match(deserialize_message(raw_pred, PredictedObjects), msg)
        report['flash'].append({'paths_checked': checked, 'paths_match': same,
                                'stamp': [msg.header.stamp.sec, msg.header.stamp.nanosec],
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
