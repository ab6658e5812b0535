"""Autoware interop over real DDS: TrackedObjects in, PredictedObjects + flash_msgs (covariances) out.

The node runs with `input_type: autoware` against the test-only autoware_perception_msgs
stand-in (test/interfaces/, Autoware's package, message names and field layout, built by
`make test-interfaces`), so the DDS type names are Autoware's. The Autoware side is a separate
process (test/autoware_peer.py) that uses the generated rclpy classes of the stand-in: real
frames of the bundled real NGSIM I-80 bag, 150 vehicles, plus one pedestrian per frame.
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
N_FRAMES, N_AGENTS = 12, 150


def test_tracked_objects_in_predicted_objects_and_covariances_out(tmp_path: Path):
    env = autoware_env()
    node = NodeProcess(tmp_path, '-p', 'site:=i80', '-p', 'input_type:=autoware', env=env)
    try:
        node.wait_ready()
        peer = subprocess.run([sys.executable, str(ROOT / 'test' / 'autoware_peer.py'),
                               str(ROOT / 'bags' / 'i80_real_scene'), str(N_FRAMES), str(N_AGENTS)],
                              env=env, capture_output=True, text=True, timeout=240)
        assert peer.returncode == 0, peer.stderr[-3000:]
        report = json.loads(peer.stdout.strip().splitlines()[-1])
        assert node.alive(), node.log()
        assert node.signal(signal.SIGTERM, timeout=5.0) == 0
    finally:
        node.close()
    assert len(report['predicted_objects']) == len(report['flash']) == N_FRAMES, node.log()
    for out, flash in zip(report['predicted_objects'], report['flash'], strict=True):
        assert out['stamp'] == out['sent_stamp'] == flash['stamp'] and out['frame_id'] == 'map'
        # every car predicted under its own UUID; the pedestrian is not
        assert sorted(o['uuid'] for o in out['objects']) == sorted(out['sent'])
        assert flash['n_agents'] == N_AGENTS and flash['cov_positive']
        for o in out['objects']:
            assert o['n_paths'] >= 1 and abs(o['confidence_sum'] - 1.0) < 1e-4 and o['confidences_sorted']
            assert set(o['poses']) == {51}  # the current pose, then 50 steps of 0.1 s
            assert set(o['time_step_ns']) == {100_000_000}
            assert o['start'] == out['sent'][o['uuid']]  # the path starts at the current pose
            assert o['label'] == 1  # CAR, copied from the input
    counters = json.loads(node.log().split('counters ')[-1].strip().splitlines()[0])  # logged at exit
    assert counters['answered'] == N_FRAMES and counters['rejected'] == 0
    assert counters['rows_not_predicted'] == N_FRAMES  # one pedestrian a frame, counted
