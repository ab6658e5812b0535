"""Packaging: what catkin_pkg and colcon see, so `colcon build` makes an ament_python package."""

import configparser
import re

from catkin_pkg.package import parse_package


def test_package_xml_is_format_3_ament_python(repo_root):
    pkg = parse_package(str(repo_root / 'package.xml'))
    assert pkg.package_format == 3
    assert pkg.name == 'flash_ros'
    assert pkg.get_build_type() == 'ament_python'
    assert [str(lic) for lic in pkg.licenses] == ['Apache-2.0']
    exec_deps = {d.name for d in pkg.exec_depends}
    for dep in ('rclpy', 'flash_msgs', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'visualization_msgs',
                'diagnostic_msgs', 'builtin_interfaces'):
        assert dep in exec_deps
    assert 'python3-pytest' in {d.name for d in pkg.test_depends}
    # rosdep keys only: no invented `-pip` keys (the pip-only packages are in requirements.txt), no torch
    assert not [d for d in exec_deps if d.endswith('-pip') or 'torch' in d]
    python_keys = {d for d in exec_deps if d.startswith('python3-')}
    assert python_keys == {'python3-numpy', 'python3-yaml', 'python3-tqdm', 'python3-matplotlib'}


def test_flash_msgs_is_an_interface_package(repo_root):
    pkg = parse_package(str(repo_root / 'interfaces' / 'flash_msgs' / 'package.xml'))
    assert pkg.name == 'flash_msgs' and pkg.get_build_type() == 'ament_cmake'
    assert 'rosidl_interface_packages' in [g.name for g in pkg.member_of_groups]
    listed = re.findall(r'"msg/(\w+)\.msg"', (repo_root / 'interfaces' / 'flash_msgs' / 'CMakeLists.txt').read_text())
    assert sorted(listed) == sorted(p.stem for p in (repo_root / 'interfaces' / 'flash_msgs' / 'msg').glob('*.msg'))


def test_setup_cfg_installs_scripts_where_ros2_run_looks(repo_root):
    cfg = configparser.ConfigParser()
    cfg.read(repo_root / 'setup.cfg')
    assert cfg['develop']['script_dir'] == '$base/lib/flash_ros'
    assert cfg['install']['install_scripts'] == '$base/lib/flash_ros'


def test_every_console_script_points_at_an_existing_main(repo_root):
    import importlib

    text = (repo_root / 'setup.py').read_text()
    entries = re.findall(r"'(\w+) = ([\w.]+):(\w+)'", text)
    assert {'predictor', 'ngsim_to_bag', 'replay', 'evaluate', 'train'} <= {name for name, _, _ in entries}
    for name, module, func in entries:
        assert callable(getattr(importlib.import_module(module), func)), name


def test_requirements_are_pinned_and_torch_is_the_cpu_file(repo_root):
    lines = [ln.split('#')[0].strip() for ln in (repo_root / 'requirements.txt').read_text().splitlines()]
    lines = [ln for ln in lines if ln]
    assert all('==' in ln for ln in lines), [ln for ln in lines if '==' not in ln]
    assert 'torch==2.13.0' in lines
