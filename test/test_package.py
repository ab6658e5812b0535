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
    for dep in ('rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'visualization_msgs',
                'builtin_interfaces'):
        assert dep in exec_deps
    assert 'python3-pytest' in {d.name for d in pkg.test_depends}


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
