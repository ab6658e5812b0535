"""The README's stack commands, run as printed with the real `ros2 launch` and `ros2 run`; the launch file.

The `ros2 launch` / `ros2 run` lines of the README's stack section (its ```bash blocks) are
extracted, so this test breaks when the README changes, and each runs through `bash` after
`source install/setup.bash`, in an environment without the venv (what the setup script must
provide). Each must start, get ready, answer frames over DDS and stop cleanly on Ctrl-C (SIGINT
to the process group, as a terminal sends it; `ros2 run` does not forward signals). The Autoware
command answers real TrackedObjects with real PredictedObjects (Autoware's package, built by
`make build`). The launch file is also checked statically: everything it names exists.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from node_support import READY_TIMEOUT, Probe, autoware_env, installed, package_prefix
from test_node_autoware import check_report, run_peer

from flash_ros.config import field_specs
from flash_ros.ros import bag as bagio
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


# --------------------------------------------------------------------------- the README's stack commands

AUTOWARE_ARGS = ('input_type:=autoware', 'input_objects:=/perception/object_recognition/tracking/objects',
                 'output_predicted_objects:=/perception/object_recognition/objects')
N_FRAMES = 5


def stack_commands() -> list[str]:
    """The `ros2 launch` / `ros2 run` commands of the README's stack section (code blocks, continuation lines
    joined, and inline code)."""
    readme = (ROOT / 'README.md').read_text()
    section = readme.split('\n## Running it in a stack\n', 1)[1].split('\n## ', 1)[0]
    out = []
    for block in re.findall(r'```bash\n(.*?)```', section, flags=re.S):
        for line in block.replace('\\\n', ' ').splitlines():
            line = ' '.join(line.split('#', 1)[0].split())
            if line.startswith(('ros2 launch ', 'ros2 run ')):
                out.append(line)
    prose = re.sub(r'```.*?```', '', section, flags=re.S)
    out += [' '.join(c.split()) for c in re.findall(r'`(ros2 (?:launch|run) [^`]+)`', prose)]  # inline ones too
    return out


def _clean_env() -> dict[str, str]:
    """os.environ as a new terminal has it: no venv, no sourced workspace (the DDS isolation of conftest kept)."""
    venv = str(ROOT / '.venv')
    env = {k: v for k, v in os.environ.items()
           if k not in ('VIRTUAL_ENV', 'AMENT_PREFIX_PATH', 'PYTHONPATH', 'LD_LIBRARY_PATH', 'COLCON_PREFIX_PATH',
                        'CMAKE_PREFIX_PATH', '_ROS_WHEELS_BOOTSTRAP_COMPLETE')}  # the wheels' re-exec guard
    env['PATH'] = ':'.join(p for p in env.get('PATH', '').split(':') if p and not p.startswith(venv)
                           and not p.startswith(str(ROOT / 'install')))
    return env


class Shell:
    """`bash -c 'source install/setup.bash && <command>'` in its own process group, output to a log."""

    def __init__(self, command: str, log: Path) -> None:
        self.log_path = log
        self._log = open(log, 'wb')  # noqa: SIM115 - closed in close()
        # env --default-signal=INT: a shell that runs these tests in the background (`make test &`) starts them
        # with SIGINT ignored, and an ignored SIGINT is inherited; a terminal's shell has it at the default
        self.proc = subprocess.Popen(['env', '--default-signal=INT', 'bash', '-c',
                                      f'source install/setup.bash && {command}'], cwd=ROOT,
                                     env=_clean_env(), stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def log(self) -> str:
        return self.log_path.read_text(errors='replace')

    def wait_ready(self) -> None:
        end = time.monotonic() + READY_TIMEOUT
        while 'ready:' not in self.log():
            if self.proc.poll() is not None or time.monotonic() > end:
                pytest.fail(f'not ready (status {self.proc.poll()}):\n{self.log()[-4000:]}')
            time.sleep(0.1)

    def ctrl_c(self, timeout: float = 20.0) -> int:
        """SIGINT to the whole process group (a terminal's Ctrl-C); the exit status."""
        os.killpg(self.proc.pid, signal.SIGINT)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f'still running {timeout} s after Ctrl-C:\n{self.log()[-4000:]}')

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=10)
        self._log.close()


def _stopped_cleanly(shell: Shell) -> None:
    status = shell.ctrl_c()
    log = shell.log()
    assert status == 0, f'exit status {status}:\n{log[-4000:]}'
    assert 'Traceback' not in log and 'process has died' not in log, log[-4000:]
    assert 'counters ' in log, log[-4000:]  # the node's own shutdown (it logs its counters at exit)


def test_readme_has_the_stack_commands():
    commands = stack_commands()
    assert any(c.startswith('ros2 launch flash_ros predictor.launch.xml') for c in commands), commands
    assert any(c.startswith('ros2 run flash_ros predictor') for c in commands), commands
    (aw,) = [c for c in commands if 'input_type:=autoware' in c]
    assert aw.startswith('ros2 launch flash_ros predictor.launch.xml ') and all(a in aw.split() for a in AUTOWARE_ARGS)
    assert any(a.startswith('map_path:=') for a in aw.split()), aw


@pytest.mark.parametrize('command', [c for c in stack_commands() if 'input_type:=autoware' not in c])
def test_readme_stack_command_answers_frames_and_stops_on_ctrl_c(command: str, tmp_path: Path):
    frames = [m.data for m in bagio.read_raw(ROOT / 'bags' / 'i80_real_scene', ['/objects'])][:N_FRAMES]
    shell = Shell(command, tmp_path / 'shell.log')
    probe = None
    try:
        shell.wait_ready()
        probe = Probe()
        probe.wait_connected()
        for raw in frames:
            probe.send(bytes(raw))
        probe.wait_for(lambda: len(probe.predictions) == N_FRAMES, 60.0, f'{N_FRAMES} predictions')
        assert probe.counters['answered'] == N_FRAMES and probe.counters['rejected'] == 0
        _stopped_cleanly(shell)
    finally:
        if probe is not None:
            probe.close()
        shell.close()


def test_readme_autoware_command_answers_tracked_objects_every_frame(tmp_path: Path):
    """The issue's Autoware command, as the README prints it: real TrackedObjects in, real PredictedObjects out."""
    (command,) = [c for c in stack_commands() if 'input_type:=autoware' in c]
    env = autoware_env()
    shell = Shell(command, tmp_path / 'shell.log')
    try:
        shell.wait_ready()
        n_frames, n_agents = 8, 100
        report = run_peer(env, n_frames, n_agents, '--input', '/perception/object_recognition/tracking/objects',
                          '--predicted', '/perception/object_recognition/objects')
        check_report(report, n_frames, n_agents)
        _stopped_cleanly(shell)
    finally:
        shell.close()


def test_params_file_applies_to_a_renamed_namespaced_node(tmp_path: Path):
    """Through the real `ros2 launch`: the `/**:` file keys apply whatever the node is called."""
    doc = yaml.safe_load((package_prefix() / 'share' / 'flash_ros' / 'config' / 'predictor.yaml').read_text())
    doc['/**']['ros__parameters'].update(method='cv', drop_after=2.5)
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(doc))
    shell = Shell(f'ros2 launch flash_ros predictor.launch.xml node_name:=flash namespace:=/perception site:=i80 '
                  f'params_file:={params}', tmp_path / 'shell.log')
    try:
        shell.wait_ready()
        assert '[perception.flash]: ready: method=cv site=i80' in shell.log()  # file (method) and launch (site)
        _stopped_cleanly(shell)
    finally:
        shell.close()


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
