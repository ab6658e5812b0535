"""Packaging: what catkin_pkg and colcon see, so `colcon build` makes an ament_python package."""

import ast
import configparser
import re
import sys

import pytest
from catkin_pkg.package import parse_package
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet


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
    assert python_keys == {'python3-numpy', 'python3-yaml', 'python3-tqdm', 'python3-matplotlib',
                           # for the pip-only rosbags and pyxodr, installed with --no-deps (README)
                           'python3-scipy', 'python3-shapely', 'python3-lxml', 'python3-rich', 'python3-ruamel.yaml',
                           'python3-typing-extensions'}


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


@pytest.mark.ros  # the predictor's main imports rclpy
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


def test_every_rosdep_key_exists_in_rosdistro(repo_root):
    """Every dependency key of both package.xml files is a workspace package or a key in the rosdistro snapshot
    (test/rosdep_keys.txt, rewritten from a rosdistro checkout by test/rosdep_snapshot.py)."""
    sys.path.insert(0, str(repo_root / 'test'))
    from rosdep_snapshot import SNAPSHOT, package_keys
    snapshot = {ln.split()[0] for ln in SNAPSHOT.read_text().splitlines() if ln and not ln.startswith('#')}
    assert 'ros/rosdistro commit' in SNAPSHOT.read_text() and len(snapshot) > 20
    keys, own = package_keys()
    assert own == {'flash_ros', 'flash_msgs'} and {'rclpy', 'python3-numpy', 'ament_cmake'} <= keys
    assert not keys - snapshot, f'not checked against rosdistro: {sorted(keys - snapshot)} (run rosdep_snapshot.py)'


def _setup_kwargs(repo_root) -> dict:
    call = next(n for n in ast.walk(ast.parse((repo_root / 'setup.py').read_text()))
                if isinstance(n, ast.Call) and getattr(n.func, 'id', '') == 'setup')
    return {k.arg: ast.literal_eval(k.value) for k in call.keywords if k.arg in ('python_requires', 'install_requires')}


def _pins(path) -> dict[str, str]:
    reqs = [Requirement(ln.split('#')[0]) for ln in path.read_text().splitlines() if ln.split('#')[0].strip()]
    return {r.name.lower().replace('_', '-'): next(iter(r.specifier)).version for r in reqs}


@pytest.mark.parametrize('requirements, python', [('requirements.txt', '3.11'), ('requirements-noble.txt', '3.12')])
def test_setup_bounds_admit_both_pinned_environments(repo_root, requirements, python):
    """setup.py's python_requires and lower bounds hold for the venv pins and for Noble's (`make test-noble`)."""
    kw = _setup_kwargs(repo_root)
    assert SpecifierSet(kw['python_requires']).contains(python + '.0')
    pins = _pins(repo_root / requirements)
    bounds = [Requirement(r) for r in kw['install_requires'] if r != 'setuptools']
    assert {'numpy', 'pyyaml', 'tqdm', 'matplotlib', 'rosbags', 'pyxodr'} <= {r.name for r in bounds}
    for req in bounds:
        assert not any(s.operator == '==' for s in req.specifier), f'{req}: a bound, not a pin (pins: {requirements})'
        assert req.specifier.contains(pins[req.name.lower()]), f'{requirements} pins {req.name}=={pins[req.name]}'


def test_noble_pins_are_noble_versions(repo_root):
    pins = _pins(repo_root / 'requirements-noble.txt')
    assert (pins['numpy'], pins['pyyaml'], pins['tqdm']) == ('1.26.4', '6.0.1', '4.66.2')
    assert pins['matplotlib'].startswith(('3.6.', '3.7.', '3.8.'))
    assert 'torch' not in pins and not [p for p in pins if p.startswith('ros-')]


def test_readme_no_deps_pip_line_is_complete(repo_root):
    """The README's `pip install --no-deps` list plus package.xml's python3-* keys hold every dependency of the
    pip-only packages (as installed here), at the versions requirements-noble.txt pins."""
    from importlib.metadata import requires

    text = (repo_root / 'README.md').read_text().replace('\\\n', ' ')
    (line,) = [ln for ln in text.splitlines() if ln.startswith('pip install') and '--no-deps' in ln]
    listed = dict(a.split('==') for a in line.split() if '==' in a)
    listed = {k.lower().replace('_', '-'): v for k, v in listed.items()}
    assert {'rosbags', 'mcap', 'mcap-ros2-support', 'pyxodr', 'lanelet2'} <= set(listed)
    noble = _pins(repo_root / 'requirements-noble.txt')
    assert {k: noble.get(k) for k in listed} == listed, 'README pins differ from requirements-noble.txt'
    keys = {d.name for d in parse_package(str(repo_root / 'package.xml')).exec_depends}
    uncovered = []
    for pkg in listed:
        for spec in requires(pkg) or []:
            req = Requirement(spec)
            if req.marker and not req.marker.evaluate({'extra': ''}):
                continue
            name = req.name.lower().replace('_', '-')
            key = {'pyyaml': 'python3-yaml'}.get(name, 'python3-' + name)
            if name not in listed and key not in keys:
                uncovered.append(f'{pkg} needs {req}')
    assert not uncovered, uncovered
