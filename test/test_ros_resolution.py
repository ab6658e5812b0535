"""What `ros2 run flash_ros predictor` resolves to, and that it starts and stops cleanly.

The ros2 CLI is not on PyPI, so this test does its lookup by hand: the ament index prefix of
flash_ros (`get_package_prefix`, what `ros2 run` uses) + `lib/flash_ros/predictor`. The
installed executable must exist, be executable, start (its topics appear in the ROS graph)
and exit with status 0 within 2 s of SIGINT and of SIGTERM.
"""

import os
import signal
import time
from pathlib import Path

import pytest
from node_support import INPUT, PREDICTIONS, NodeProcess, Probe, installed, package_prefix

pytestmark = pytest.mark.ros


def test_ros_run_resolves_to_the_installed_predictor(repo_root: Path):
    prefix = package_prefix()
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'flash_ros'
    assert marker.is_file(), f'{marker}: no ament index entry'
    exe = installed('predictor')
    assert exe == prefix / 'lib' / 'flash_ros' / 'predictor'
    assert os.access(exe, os.X_OK)
    text = exe.read_text()
    assert "'predictor'" in text and 'flash-ros' in text, f'{exe} is not the flash_ros console script'


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_predictor_starts_and_exits_zero_on(sig, tmp_path: Path):
    node = NodeProcess(tmp_path)
    probe = None
    try:
        node.wait_ready()
        probe = Probe()
        end = time.monotonic() + 30
        while time.monotonic() < end:
            topics = dict(probe.node.get_topic_names_and_types())
            if INPUT in topics and PREDICTIONS in topics:
                break
            time.sleep(0.05)
        assert topics.get(INPUT) == ['sensor_msgs/msg/PointCloud2'], f'graph: {topics}'
        assert topics.get(PREDICTIONS) == ['sensor_msgs/msg/PointCloud2'], f'graph: {topics}'
        assert node.alive()
        t0 = time.monotonic()
        rc = node.signal(sig, timeout=2.0)
        assert rc == 0, f'exit status {rc} after {sig.name}:\n{node.log()}'
        assert time.monotonic() - t0 < 2.0
        assert 'Traceback' not in node.log(), node.log()
    finally:
        if probe is not None:
            probe.close()
        node.close()


def test_predictor_exits_zero_on_signal_during_startup(tmp_path: Path):
    """A signal that arrives while the node still imports / loads the map must not leave a traceback."""
    node = NodeProcess(tmp_path)
    try:
        node.wait_catching(signal.SIGTERM)  # its handler is the first thing main() installs
        assert 'ready:' not in node.log(), 'node was ready before the test could signal it during start-up'
        rc = node.signal(signal.SIGTERM, timeout=2.0)
        assert rc == 0, f'exit status {rc}:\n{node.log()}'
        assert 'Traceback' not in node.log(), node.log()
    finally:
        node.close()
