"""`replay`: play a bag's topics into live ROS 2 topics with the original timing (times a rate).

Example: replay bags/i80_real_scene --rate 2 --clock --topic-remap /objects:=/predictor/input/objects

Why our own player beside `ros2 bag play`: it needs no ROS install beyond rclpy, it publishes
the stored CDR bytes untouched (no decode/encode, so what the node gets is bit-identical to
the bag), and it can wait for subscribers before starting and for every reliable subscriber
to acknowledge every message before exiting, which makes a replay a deterministic test input.

Latched topics of the bag (offered transient-local: /flash/metadata, /map/markers) are
published once, before the timed stream, with transient-local QoS; the others are published
reliable, keep-last `--qos-depth`, at `bag time / rate` after the start. `--clock` publishes
rosgraph_msgs/Clock with each message's bag time (for nodes with use_sim_time).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from flash_ros.ros import bag as bagio

_TYPES = {
    'sensor_msgs/msg/PointCloud2': ('sensor_msgs.msg', 'PointCloud2'),
    'visualization_msgs/msg/MarkerArray': ('visualization_msgs.msg', 'MarkerArray'),
    'std_msgs/msg/String': ('std_msgs.msg', 'String'),
    'std_msgs/msg/Float64': ('std_msgs.msg', 'Float64'),
    'rosgraph_msgs/msg/Clock': ('rosgraph_msgs.msg', 'Clock'),
}


def msg_class(msgtype: str):
    """The rclpy message class of a ROS type name like 'sensor_msgs/msg/PointCloud2'."""
    import importlib

    pkg, _, name = msgtype.partition('/msg/')
    module, cls = _TYPES.get(msgtype, (f'{pkg}.msg', name))
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError):
        raise bagio.BagError(f'message type {msgtype} is not available to rclpy') from None


def parse_remaps(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        src, sep, dst = item.partition(':=')
        if not sep or not src.startswith('/') or not dst:
            raise ValueError(f'--topic-remap expects /from:=/to, got {item!r}')
        out[src] = dst
    return out


def replay(bag: Path, *, rate: float = 1.0, clock: bool = False, remap: dict[str, str] | None = None,
           topics: list[str] | None = None, wait_subscribers: int = 0, wait_timeout: float = 10.0,
           ack_timeout: float = 10.0, qos_depth: int = 1000, linger: float = 0.0, node_name: str = 'flash_replay',
           log: Callable[[str], None] = print) -> dict[str, int]:
    """Publish the bag; returns the count of messages published per (remapped) topic."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    remap = remap or {}
    info = bagio.topics(bag)
    wanted = list(info) if topics is None else topics
    unknown = [t for t in wanted if t not in info]
    if unknown:
        raise bagio.BagError(f'{bag}: no topic(s) {", ".join(unknown)} (has {", ".join(sorted(info))})')
    latched = _latched_topics(bag)

    own_context = not rclpy.ok()
    if own_context:
        rclpy.init(args=[sys.argv[0]])  # our options are not ROS remap rules
    node = rclpy.create_node(node_name)
    try:
        pubs = {}
        for t in wanted:
            is_latched = t in latched
            q = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if is_latched else qos_depth,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL if is_latched else DurabilityPolicy.VOLATILE)
            pubs[t] = node.create_publisher(msg_class(info[t][0]), remap.get(t, t), q)
        clock_pub = None
        if clock:
            clock_pub = node.create_publisher(msg_class('rosgraph_msgs/msg/Clock'), '/clock',
                                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        timed = [t for t in wanted if t not in latched]
        if wait_subscribers > 0:
            _wait_for(node, [pubs[t] for t in timed] or list(pubs.values()), wait_subscribers, wait_timeout, log)
        counts = {remap.get(t, t): 0 for t in wanted}
        for m in bagio.read_raw(bag, [t for t in wanted if t in latched]) if len(timed) < len(wanted) else ():
            pubs[m.topic].publish(m.data)
            counts[remap.get(m.topic, m.topic)] += 1
        from flash_ros.ros import codec

        t0_bag = t0_wall = None
        for m in bagio.read_raw(bag, timed) if timed else ():  # streamed: bounded memory on long bags
            if t0_bag is None:
                t0_bag, t0_wall = m.timestamp, time.monotonic()
            due = t0_wall + (m.timestamp - t0_bag) * 1e-9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if clock_pub is not None:
                clock_pub.publish(codec.encode_clock(m.timestamp * 1e-9))
            pubs[m.topic].publish(m.data)
            counts[remap.get(m.topic, m.topic)] += 1
        for t, pub in pubs.items():
            if not pub.wait_for_all_acked(Duration(seconds=ack_timeout)):
                log(f'replay: warning: not every subscriber acknowledged {remap.get(t, t)} within {ack_timeout} s')
        if linger > 0:
            end = time.monotonic() + linger
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.1)
        return counts
    finally:
        node.destroy_node()
        if own_context:
            rclpy.try_shutdown()


def _latched_topics(bag: Path) -> set[str]:
    """Topics whose connection offered transient-local durability."""
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        return {c.topic for c in reader.connections if bagio._latched(c)}


def _wait_for(node, pubs, n: int, timeout: float, log) -> None:
    import rclpy

    end = time.monotonic() + timeout
    while any(p.get_subscription_count() < n for p in pubs):
        if time.monotonic() > end:
            have = {p.topic_name: p.get_subscription_count() for p in pubs}
            raise TimeoutError(f'replay: fewer than {n} subscriber(s) after {timeout} s: {have}')
        rclpy.spin_once(node, timeout_sec=0.05)
    log(f'replay: {n} subscriber(s) on {", ".join(p.topic_name for p in pubs)}')


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='replay', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('bag', type=Path, help='rosbag2 folder (metadata.yaml + .mcap)')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor (default 1)')
    p.add_argument('--clock', action='store_true', help='publish /clock with the bag time')
    p.add_argument('--topic-remap', action='append', default=[], metavar='FROM:=TO', help='rename a topic')
    p.add_argument('--topics', nargs='+', default=None, help='play only these bag topics')
    p.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                   help='wait until every timed topic has N subscribers before starting')
    p.add_argument('--wait-timeout', type=float, default=None, metavar='S',
                   help='give up waiting for the subscribers after S seconds (default 10)')
    p.add_argument('--ack-timeout', type=float, default=10.0, metavar='S',
                   help='wait this long for reliable subscribers to acknowledge everything before exiting')
    p.add_argument('--qos-depth', type=int, default=1000, help='keep-last depth of the timed topics')
    p.add_argument('--linger', type=float, default=0.0, metavar='S',
                   help='stay alive this long after the end (late joiners still get the latched topics)')
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.rate <= 0:
        parser().error('--rate must be > 0')
    if args.wait_timeout is not None and args.wait_for_subscribers <= 0:
        parser().error('--wait-timeout bounds the wait for subscribers, which only --wait-for-subscribers N (N > 0) '
                       'makes')
    if args.wait_timeout is None:
        args.wait_timeout = 10.0
    try:
        remap = parse_remaps(args.topic_remap)
    except ValueError as exc:
        parser().error(str(exc))
    try:
        counts = replay(args.bag, rate=args.rate, clock=args.clock, remap=remap, topics=args.topics,
                        wait_subscribers=args.wait_for_subscribers, wait_timeout=args.wait_timeout,
                        ack_timeout=args.ack_timeout, qos_depth=args.qos_depth, linger=args.linger,
                        log=lambda m: print(m, file=sys.stderr))
    except (bagio.BagError, TimeoutError) as exc:
        print(f'replay: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(f'replay: published {counts}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
