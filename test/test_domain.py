"""DDS isolation: two runs at once never exchange messages (flash_ros.ros.domain, used by conftest and the demo).

Four processes talk on one topic name at the same time: two that each call `isolate()` (as every
test session and `make demo` do), and, as the control that shows the check can fail, two on one
shared domain. Each publishes its own token and records what it hears.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from flash_ros.ros.domain import isolate

TALKER = textwrap.dedent('''
    import json, sys, time
    token, own = sys.argv[1], sys.argv[2] == 'isolate'
    domain = None
    if own:
        from flash_ros.ros.domain import isolate
        domain = isolate()
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node('talker_' + token)
    heard = set()
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(String, '/flash_ros_isolation', lambda m: heard.add(m.data), qos)
    pub = node.create_publisher(String, '/flash_ros_isolation', qos)
    end = time.monotonic() + 8.0
    while time.monotonic() < end:
        pub.publish(String(data=token))
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps({'domain': domain, 'heard': sorted(heard)}))
    node.destroy_node()
    rclpy.try_shutdown()
''')


@pytest.mark.ros
def test_two_isolated_runs_never_meet_and_two_on_one_domain_do(tmp_path):
    shared_env: dict[str, str] = dict(os.environ)
    shared = isolate(shared_env, lock_dir=None)  # reserved for the control pair, so no isolated run takes it
    runs = {}
    for token, mode in (('a', 'isolate'), ('b', 'isolate'), ('c', 'shared'), ('d', 'shared')):
        env = shared_env if mode == 'shared' else dict(os.environ)
        runs[token] = subprocess.Popen([sys.executable, '-c', TALKER, token, mode], env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True)
    out = {}
    for token, proc in runs.items():
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, stderr[-2000:]
        out[token] = json.loads(stdout.strip().splitlines()[-1])
    assert out['a']['domain'] != out['b']['domain'] and shared not in (out['a']['domain'], out['b']['domain'])
    assert out['a']['heard'] == ['a'] and out['b']['heard'] == ['b']  # each hears itself only
    assert out['c']['heard'] == out['d']['heard'] == ['c', 'd']  # the control: one domain, they meet
