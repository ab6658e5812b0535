"""The installed predictor fails fast, with a message that names the culprit, when it cannot work.

Missing or corrupt map and model files end the process with status 1 and the file's path in
the message; bad parameters (out of range, wrong type, unknown value, unknown name in the
params file) name the parameter. Nothing is half-started: the node never gets to "ready".
"""

from __future__ import annotations

import shutil
import signal
from pathlib import Path

import pytest
import yaml
from node_support import NodeProcess, installed_params

from flash_ros.profiles.experts import BUNDLED_DIR, weight_file

pytestmark = pytest.mark.ros


def _fails(tmp: Path, *ros_args: str, params: Path | None = None) -> str:
    node = NodeProcess(tmp, *ros_args, params=params, name='startup')
    try:
        rc = node.wait_exit(timeout=90.0)
        log = node.log()
    finally:
        node.close()
    assert rc == 1, f'exit status {rc}, expected 1:\n{log}'
    assert 'ready:' not in log, log
    assert 'Traceback' not in log, log
    assert 'cannot start' in log, log
    return log


def test_missing_map_file_is_named(tmp_path: Path):
    missing = tmp_path / 'no_such_map.xodr'
    log = _fails(tmp_path, '-p', f'map_path:={missing}')
    assert str(missing) in log


def test_corrupt_map_file_is_named(tmp_path: Path):
    bad = tmp_path / 'corrupt.xodr'
    bad.write_text('<OpenDRIVE><header revMajor="1"><road id=')
    log = _fails(tmp_path, '-p', f'map_path:={bad}')
    assert str(bad) in log


def test_missing_model_folder_is_named(tmp_path: Path):
    missing = tmp_path / 'no_weights'
    log = _fails(tmp_path, '-p', f'model_dir:={missing}')
    assert str(missing) in log


def test_corrupt_weight_file_is_named(tmp_path: Path):
    models = tmp_path / 'models'
    shutil.copytree(BUNDLED_DIR, models)
    victim = models / weight_file(3)
    victim.write_bytes(victim.read_bytes()[:100])  # truncated download
    log = _fails(tmp_path, '-p', f'model_dir:={models}')
    assert str(victim) in log


@pytest.mark.parametrize('arg, name', [
    ('trajectory.lookahead:=500.0', 'trajectory.lookahead'),
    ('qos_depth:=1.5', 'qos_depth'),
    ('method:=magic', 'method'),
])
def test_bad_parameter_is_named(tmp_path: Path, arg: str, name: str):
    log = _fails(tmp_path, '-p', arg)
    assert name in log


def test_unknown_parameter_in_params_file_is_named(tmp_path: Path):
    doc = yaml.safe_load(installed_params().read_text())
    doc['/**']['ros__parameters']['inference']['sigma_z'] = 0.3  # a typo / stale setting
    params = tmp_path / 'typo.yaml'
    params.write_text(yaml.safe_dump(doc))
    log = _fails(tmp_path, params=params)
    assert 'inference.sigma_z' in log


def test_typo_outside_groups_is_named_with_a_suggestion(tmp_path: Path):
    log = _fails(tmp_path, '-p', 'max_gapp:=3.0')
    assert 'max_gapp (did you mean max_gap?)' in log


def test_unrelated_shared_parameter_is_only_logged(tmp_path: Path):
    """A `/**:` section shared by every node of a launch must not stop this one."""
    doc = yaml.safe_load(installed_params().read_text())
    doc['/**']['ros__parameters']['robot_description_topic'] = '/robot_description'
    params = tmp_path / 'shared.yaml'
    params.write_text(yaml.safe_dump(doc))
    node = NodeProcess(tmp_path, params=params, name='shared')
    try:
        node.wait_ready()
        assert "ignoring parameter 'robot_description_topic'" in node.log()
        assert node.signal(signal.SIGTERM, timeout=2.0) == 0
    finally:
        node.close()


def test_malformed_ros_arguments_are_reported(tmp_path: Path):
    log = _fails(tmp_path, '-p', 'no_value_here')
    assert "no_value_here" in log and 'ROS initialisation failed' in log
