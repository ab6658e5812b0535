"""Autoware interop over real DDS with Autoware's real package: TrackedObjects in, PredictedObjects out.

autoware_perception_msgs is the upstream package (1.12.0, commit 7025d8f7) that `make build`
builds from ../shared/ros/autoware_msgs into install/. The node runs with `input_type: autoware`;
the Autoware side is a separate process (test/autoware_peer.py) that builds its messages with the
package's rclpy classes: real frames of the bundled real NGSIM I-80 bag, 150 vehicles (one a BUS),
plus a pedestrian and an animal per frame. The same peer drives the README's Autoware launch
command in test_launch.py.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from node_support import NodeProcess, autoware_env

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
PEER = ROOT / 'test' / 'autoware_peer.py'
N_FRAMES, N_AGENTS = 12, 150


def run_peer(env: dict[str, str], n_frames: int, n_agents: int, *topics: str) -> dict:
    """Run the Autoware peer on the bundled real I-80 scene; its JSON report."""
    peer = subprocess.run([sys.executable, str(PEER), str(ROOT / 'bags' / 'i80_real_scene'), str(n_frames),
                           str(n_agents), *topics], env=env, capture_output=True, text=True, timeout=240)
    assert peer.returncode == 0, peer.stderr[-3000:]
    return json.loads(peer.stdout.strip().splitlines()[-1])


def check_report(report: dict, n_frames: int, n_agents: int) -> None:
    """Every frame answered: one PredictedObject per predicted input object (by UUID), confidences summing
    to 1, each path the current pose then one pose per 0.1 s, equal to the flash_msgs modes at those times."""
    assert len(report['predicted_objects']) == len(report['flash']) == n_frames
    labels = report['labels']
    for out, flash in zip(report['predicted_objects'], report['flash'], strict=True):
        assert out['stamp'] == out['sent_stamp'] == flash['stamp'] and out['frame_id'] == 'map'
        # every vehicle predicted once under its own UUID; the pedestrian and the animal are not
        assert sorted(o['uuid'] for o in out['objects']) == sorted(out['sent'])
        assert flash['n_agents'] == n_agents and flash['cov_positive']
        assert flash['paths_match'] and flash['paths_checked'] >= n_agents
        for o in out['objects']:
            assert o['n_paths'] >= 1 and abs(o['confidence_sum'] - 1.0) < 1e-4 and o['confidences_sorted']
            assert set(o['poses']) == {51}  # the current pose, then 50 steps of 0.1 s
            assert set(o['time_step_ns']) == {100_000_000}
            assert o['start'] == out['sent'][o['uuid']]  # the path starts at the current pose
            assert o['label'] == labels['BUS' if o['uuid'] == out['bus'] else 'CAR']  # copied from the input


def test_tracked_objects_in_predicted_objects_and_covariances_out(tmp_path: Path):
    env = autoware_env()
    node = NodeProcess(tmp_path, '-p', 'site:=i80', '-p', 'input_type:=autoware', env=env)
    try:
        node.wait_ready()
        report = run_peer(env, N_FRAMES, N_AGENTS)
        assert node.alive(), node.log()
        assert node.signal(signal.SIGTERM, timeout=5.0) == 0
    finally:
        node.close()
    check_report(report, N_FRAMES, N_AGENTS)
    counters = json.loads(node.log().split('counters ')[-1].strip().splitlines()[0])  # logged at exit
    assert counters['answered'] == N_FRAMES and counters['rejected'] == 0
    assert counters['rows_not_predicted'] == 2 * N_FRAMES  # a pedestrian and an animal a frame, counted
