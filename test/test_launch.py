"""The launch file, the `/**:` params file and the README's commands, checked without `ros2 launch`.

`launch` / `launch_ros` are not on PyPI, so the launch file cannot run here. It is parsed and
everything it names must exist in the colcon install: the executable, the files its arguments
point to, every parameter (a declared parameter of the node, with a default of the right type)
and every remapped topic. The node is then started the way the launch file starts it (same
params file, parameters and remaps, another name and a namespace), which shows the `/**:`
keying applies whatever the node is called.
"""

from __future__ import annotations

import re
import signal
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from node_support import NodeProcess, installed, package_prefix

from flash_ros.config import field_specs
from flash_ros.ros import node as node_mod

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = 'predictor.launch.xml'
VAR = re.compile(r'\$\(var ([a-z_]+)\)')
SHARE = re.compile(r'\$\(find-pkg-share ([a-z_]+)\)')


def _launch() -> tuple[ET.Element, dict[str, str]]:
    path = package_prefix() / 'share' / 'flash_ros' / 'launch' / LAUNCH
    assert path.is_file(), f'{path}: launch file not installed'
    assert path.read_text() == (ROOT / 'launch' / LAUNCH).read_text()
    root = ET.parse(path).getroot()
    args = {a.get('name'): a.get('default') for a in root.iter('arg')}
    return root, args


def _resolve(text: str, args: dict[str, str]) -> str:
    def share(m):
        if m.group(1) == 'flash_ros':
            return str(package_prefix() / 'share' / 'flash_ros')
        raise AssertionError(f'launch file needs package {m.group(1)}')
    for _ in range(3):
        text = SHARE.sub(share, VAR.sub(lambda m: args[m.group(1)], text))
    return text


def _node_parameters() -> dict[str, object]:
    out = {name: spec.default for name, spec in field_specs().items()}
    out.update({name: spec[0] for name, spec in node_mod.NODE_PARAM_SPECS.items()})
    out['use_sim_time'] = False
    return out


def test_launch_file_names_only_what_exists():
    root, args = _launch()
    for a in root.iter('arg'):
        assert a.get('default') is not None and a.get('description'), a.get('name')
    used = set(VAR.findall(ET.tostring(root, encoding='unicode')))
    assert used <= set(args), f'undeclared launch arguments: {used - set(args)}'
    assert set(args) <= used, f'unused launch arguments: {set(args) - used}'
    (node,) = root.iter('node')
    assert node.get('pkg') == 'flash_ros'
    installed(node.get('exec'))
    known = _node_parameters()
    for p in node.iter('param'):
        if p.get('from') is not None:
            params_file = Path(_resolve(p.get('from'), args))
            assert params_file.is_file(), params_file
            assert list(yaml.safe_load(params_file.read_text())) == ['/**']
            continue
        name = p.get('name')
        assert name in known, f'launch parameter {name!r} is not a parameter of the node'
        value = yaml.safe_load(_resolve(p.get('value'), args))
        assert type(value) is type(known[name]), f'{name}: default {value!r} is not a {type(known[name]).__name__}'
    assert args['input_type'] in node_mod.INPUT_TYPES and args['input_queue'] in node_mod.INPUT_QUEUES
    topics = {node_mod.INPUT_TOPIC, node_mod.OBJECTS_TOPIC, node_mod.PREDICTIONS_TOPIC, node_mod.AUTOWARE_TOPIC,
              node_mod.MARKERS_TOPIC}
    remapped = {r.get('from') for r in node.iter('remap')}
    assert remapped <= topics and {node_mod.INPUT_TOPIC, node_mod.OBJECTS_TOPIC} <= remapped


def _command_of_launch(args: dict[str, str]) -> list[str]:
    """The predictor's --ros-args as launch_ros builds them from the launch file (its <param> and <remap>)."""
    root, defaults = _launch()
    values = {**defaults, **args}
    (node,) = root.iter('node')
    out = ['-r', f'__node:={_resolve(node.get("name"), values)}']
    ns = _resolve(node.get('namespace'), values)
    if ns:
        out += ['-r', f'__ns:={ns}']
    for p in node.iter('param'):
        if p.get('name'):
            out += ['-p', f'{p.get("name")}:={_resolve(p.get("value"), values)}']
    for r in node.iter('remap'):
        out += ['-r', f'{r.get("from")}:={_resolve(r.get("to"), values)}']
    return out


def test_params_file_applies_to_a_renamed_namespaced_node(tmp_path: Path):
    doc = yaml.safe_load((package_prefix() / 'share' / 'flash_ros' / 'config' / 'predictor.yaml').read_text())
    doc['/**']['ros__parameters'].update(method='cv', drop_after=2.5)
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(doc))
    ros_args = _command_of_launch({'node_name': 'flash', 'namespace': '/perception', 'site': 'i80',
                                   'input_objects': '/perception/tracking/objects'})
    node = NodeProcess(tmp_path, *ros_args, params=params, name='launched')
    try:
        node.wait_ready()
        log = node.log()
        assert '[perception.flash]: ready: method=cv site=i80' in log, log  # file (method) and launch (site) both
        assert node.signal(signal.SIGTERM, timeout=5.0) == 0
    finally:
        node.close()


def test_readme_command_runs_as_typed_after_sourcing_setup():
    """README: after the quick start, `source install/setup.bash` puts the tools on PATH."""
    readme = (ROOT / 'README.md').read_text()
    assert 'source install/setup.bash' in readme
    (line,) = [x.strip() for x in readme.splitlines() if x.strip().startswith('ngsim_to_bag ')]
    done = subprocess.run(['bash', '-c', f'source install/setup.bash && {line}'], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    out = ROOT / line.split(' -o ')[1].split()[0]
    assert (out / 'metadata.yaml').is_file()
