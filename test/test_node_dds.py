"""The node's Fast DDS profile: a shared-memory segment that fits a prediction table, never over the user's settings."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from node_support import NodeProcess

from flash_ros.ros import node as node_mod
from flash_ros.ros.node import (
    FASTDDS_USER_FILES,
    FASTDDS_USER_SETTINGS,
    SHM_SEGMENT_SIZE,
    fastdds_profile,
    fastdds_profile_done,
)

NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def test_profile_written_then_removed(tmp_path: Path):
    env: dict[str, str] = {}
    assert fastdds_profile(env, cwd=tmp_path) == f'shm segment {SHM_SEGMENT_SIZE >> 20} MiB'
    path = Path(env['FASTRTPS_DEFAULT_PROFILES_FILE'])
    root = ET.parse(path).getroot()
    shm = [d for d in root.iter(f'{NS}transport_descriptor') if d.findtext(f'{NS}type') == 'SHM']
    assert [int(d.findtext(f'{NS}segment_size')) for d in shm] == [SHM_SEGMENT_SIZE]
    types = {d.findtext(f'{NS}type') for d in root.iter(f'{NS}transport_descriptor')}
    assert types == {'SHM', 'UDPv4'}  # Fast DDS' default transports, nothing else
    participant = root.find(f'{NS}participant')
    assert participant.get('is_default_profile') == 'true'
    assert participant.findtext(f'{NS}rtps/{NS}useBuiltinTransports') == 'false'
    assert SHM_SEGMENT_SIZE >= 8 * 1_210_000  # several 150-agent prediction tables (1.2 MB each)
    fastdds_profile_done(env)
    assert env == {} and not path.exists()


@pytest.mark.parametrize('name', FASTDDS_USER_SETTINGS)
def test_user_settings_left_alone(name, tmp_path: Path):
    env = {name: 'theirs.xml' if name.endswith('FILE') else 'UDPv4'}
    assert fastdds_profile(env, cwd=tmp_path) == f'user profile ({name})'
    assert env == {name: env[name]}
    fastdds_profile_done(env)  # not ours: untouched
    assert list(env) == [name]


@pytest.mark.parametrize('name', FASTDDS_USER_FILES)
def test_user_default_file_left_alone(name, tmp_path: Path):
    (tmp_path / name).write_text('<profiles/>')
    env: dict[str, str] = {}
    assert fastdds_profile(env, cwd=tmp_path) == f'user profile ({name})'
    assert env == {}


def test_other_rmw_left_alone(tmp_path: Path):
    env = {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}
    assert fastdds_profile(env, cwd=tmp_path) == 'not Fast DDS (rmw_cyclonedds_cpp)'
    assert env == {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}
    fast = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    assert fastdds_profile(fast, cwd=tmp_path).startswith('shm segment')
    path = Path(fast['FASTRTPS_DEFAULT_PROFILES_FILE'])
    fastdds_profile_done(fast)
    assert fast == {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'} and not path.exists()


def test_unwritable_temporary_folder_falls_back_to_defaults(tmp_path: Path, monkeypatch):
    def refuse(*args, **kwargs):
        raise PermissionError(13, 'Permission denied')
    monkeypatch.setattr(node_mod.tempfile, 'mkstemp', refuse)
    env: dict[str, str] = {}
    assert fastdds_profile(env, cwd=tmp_path).startswith('Fast DDS defaults (cannot write the profile')
    assert env == {}


@pytest.mark.ros
def test_installed_node_reports_its_profile(tmp_path: Path, monkeypatch):
    for name in FASTDDS_USER_SETTINGS:
        monkeypatch.delenv(name, raising=False)
    node = NodeProcess(tmp_path, '-p', 'method:=cv', '-p', 'site:=i80')
    try:
        node.wait_ready()
        ready = next(line for line in node.log().splitlines() if 'ready:' in line)
        assert f'dds=shm segment {SHM_SEGMENT_SIZE >> 20} MiB' in ready
        frozen = int(ready.split(' gc=')[1].split()[0])  # the start-up objects are out of the collector's passes
        assert frozen > 10_000, ready
        assert node.signal() == 0
    finally:
        node.close()
    assert node_mod.FASTDDS_PROFILE.count('segment_size') == 2  # open and close tag: one SHM descriptor
