"""Helpers of the node tests: the installed executables, a node process, and an rclpy probe in the test process.

Everything here is real: the executables are the ones colcon installed (found through the
ament index, as `ros2 run` would), messages go over DDS (conftest isolates the domain), and
the probe is an ordinary rclpy node publishing and recording raw CDR.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

NODE = 'predictor'
INPUT = f'/{NODE}/input/objects'
PREDICTIONS = f'/{NODE}/output/predictions'
MARKERS = f'/{NODE}/output/markers'
PROCESSING = f'/{NODE}/debug/processing_time_ms'
AGE = f'/{NODE}/debug/input_age_ms'
COUNTERS = f'/{NODE}/debug/counters'

#: Start-up of the installed node (imports torch, parses the OpenDRIVE map) on a loaded 2-core machine.
READY_TIMEOUT = 90.0


def package_prefix() -> Path:
    """What `ros2 run flash_ros ...` searches: the ament index prefix of flash_ros."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        return Path(get_package_prefix('flash_ros'))
    except PackageNotFoundError:
        pytest.fail('flash_ros is not in the ament index (AMENT_PREFIX_PATH='
                    f'{os.environ.get("AMENT_PREFIX_PATH", "")!r}): run `make test`, or `colcon build` '
                    'then `source install/setup.sh`')


def installed(name: str) -> Path:
    exe = package_prefix() / 'lib' / 'flash_ros' / name
    if not exe.is_file():
        pytest.fail(f'{exe}: not installed (colcon build did not install the {name!r} console script)')
    if not os.access(exe, os.X_OK):
        pytest.fail(f'{exe}: not executable')
    return exe


def installed_params() -> Path:
    path = package_prefix() / 'share' / 'flash_ros' / 'config' / 'predictor.yaml'
    if not path.is_file():
        pytest.fail(f'{path}: params file not installed')
    return path


@contextmanager
def in_process_nodes(name: str, site: str = 'i80') -> Iterator[Callable]:
    """make(**params) -> a real PredictorNode (the node's defaults, Autoware output off) on one rclpy node of
    this process, in its own context (no executor: the tests call process() themselves)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from flash_ros.config import PredictorConfig
    from flash_ros.ros import node as node_mod

    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    rnode = rclpy.create_node(name, context=ctx)
    cfg = PredictorConfig(site=site)
    defaults = {key: spec[0] for key, spec in node_mod.NODE_PARAM_SPECS.items()}

    def make(**params):
        return node_mod.PredictorNode(rnode, node_mod.load_predictor(cfg), cfg,
                                      dict(defaults, publish_autoware=False, **params))
    try:
        yield make
    finally:
        rnode.destroy_node()
        ctx.try_shutdown()


class NodeProcess:
    """The installed predictor as a child process, its output in a log file."""

    def __init__(self, log_dir: Path, *ros_args: str, params: Path | None = None, name: str = 'node',
                 env: dict[str, str] | None = None) -> None:
        self.log_path = log_dir / f'{name}.log'
        self.exe = installed(NODE)
        cmd = [str(self.exe), '--ros-args', '--params-file', str(params or installed_params()), *ros_args]
        self._log = open(self.log_path, 'wb')  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=os.environ.copy() if env is None else env)

    def log(self) -> str:
        return self.log_path.read_text(errors='replace')

    def wait_ready(self, timeout: float = READY_TIMEOUT) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if 'ready:' in self.log():
                return
            if self.proc.poll() is not None:
                pytest.fail(f'predictor exited with {self.proc.returncode} before it was ready:\n{self.log()}')
            time.sleep(0.05)
        pytest.fail(f'predictor not ready after {timeout} s:\n{self.log()}')

    def wait_catching(self, sig: int, timeout: float = 30.0) -> None:
        """Until the process has installed a handler for `sig` (bit sig-1 of SigCgt in /proc/<pid>/status)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                pytest.fail(f'predictor exited with {self.proc.returncode}:\n{self.log()}')
            status = Path(f'/proc/{self.proc.pid}/status').read_text()
            mask = int(next(line.split()[1] for line in status.splitlines() if line.startswith('SigCgt:')), 16)
            if mask >> (sig - 1) & 1:
                return
            time.sleep(0.005)
        pytest.fail(f'predictor installed no handler for signal {sig} within {timeout} s')

    def wait_exit(self, timeout: float) -> int:
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f'predictor still running {timeout} s later:\n{self.log()}')

    def signal(self, sig: int = signal.SIGTERM, timeout: float = 2.0) -> int:
        self.proc.send_signal(sig)
        return self.wait_exit(timeout)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self._log.close()


class Probe:
    """An rclpy node in the test process: publishes raw object tables and records the predictor's topics."""

    def __init__(self, markers: bool = False, name: str = 'probe', input_class: type | None = None) -> None:
        """`input_class`: the message class published on the node's input (default PointCloud2)."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import Float64, String
        from visualization_msgs.msg import MarkerArray

        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.lock = threading.Lock()
        self.predictions: list[bytes] = []
        self.markers: list[bytes] = []
        self.processing: list[float] = []
        self.age: list[float] = []
        self.counters: dict = {}
        self.pub = self.node.create_publisher(input_class or PointCloud2, INPUT, reliable)
        self.node.create_subscription(PointCloud2, PREDICTIONS, self._append(self.predictions), reliable, raw=True)
        self.node.create_subscription(Float64, PROCESSING, lambda m: self._add(self.processing, m.data), reliable)
        self.node.create_subscription(Float64, AGE, lambda m: self._add(self.age, m.data), reliable)
        self.node.create_subscription(String, COUNTERS, self._on_counters, latched)
        if markers:
            self.node.create_subscription(MarkerArray, MARKERS, self._append(self.markers), reliable, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _append(self, store: list) -> Callable[[bytes], None]:
        def cb(raw: bytes) -> None:
            with self.lock:
                store.append(raw)
        return cb

    def _add(self, store: list, value) -> None:
        with self.lock:
            store.append(value)

    def _on_counters(self, msg) -> None:
        with self.lock:
            self.counters = json.loads(msg.data)

    def wait_for(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if predicate():
                    return
            time.sleep(0.01)
        with self.lock:
            pytest.fail(f'timed out after {timeout} s waiting for {what}; counters {self.counters}, '
                        f'{len(self.predictions)} predictions')

    def wait_connected(self, timeout: float = 30.0) -> None:
        """Until the node's input subscription and our output subscriptions are matched."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if (self.pub.get_subscription_count() > 0
                    and self.node.count_publishers(PREDICTIONS) > 0 and self.counters):
                time.sleep(0.2)  # discovery of the reader side of our subscriptions completes too
                return
            time.sleep(0.02)
        pytest.fail(f'probe not connected to the predictor after {timeout} s')

    def send(self, raw: bytes, timeout: float = 60.0) -> None:
        """Publish one object table and wait until the node has taken it (its `received` counter)."""
        with self.lock:
            before = self.counters.get('received', 0)
        self.pub.publish(raw)
        self.wait_for(lambda: self.counters.get('received', 0) > before and not self._busy(before), timeout,
                      f'the predictor to finish message {before + 1}')

    def _busy(self, before: int) -> bool:
        c = self.counters
        return c.get('answered', 0) + c.get('rejected', 0) < before + 1

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self.thread.join(timeout=2.0)


OBJECTS = f'/{NODE}/output/objects'
PREDICTED_OBJECTS = f'/{NODE}/output/predicted_objects'
DIAGNOSTICS = '/diagnostics'
AUTOWARE_VERSION = '1.12.0'  # ../shared/ros/autoware_msgs: upstream tag 1.12.0, commit 7025d8f7


def autoware_env() -> dict[str, str]:
    """os.environ, after checking that Autoware's real autoware_perception_msgs is installed and importable."""
    import xml.etree.ElementTree as ET

    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        share = Path(get_package_share_directory('autoware_perception_msgs'))
    except PackageNotFoundError:
        pytest.fail('autoware_perception_msgs is not in the ament index: `make build` builds it from '
                    '../shared/ros/autoware_msgs into install/, then `source install/setup.sh`')
    version = ET.parse(share / 'package.xml').getroot().findtext('version')
    assert version == AUTOWARE_VERSION, f'{share}: autoware_perception_msgs {version}, expected {AUTOWARE_VERSION}'
    import autoware_perception_msgs.msg  # noqa: F401 - the rclpy classes, built from the package

    return os.environ.copy()


class TypedProbe(Probe):
    """A Probe that also records ~/output/objects (flash_msgs, raw) and /diagnostics (deserialized)."""

    def __init__(self, name: str = 'typed_probe', input_class: type | None = None) -> None:
        super().__init__(name=name, input_class=input_class)
        from diagnostic_msgs.msg import DiagnosticArray
        from flash_msgs.msg import PredictedAgents
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.objects: list[bytes] = []
        self.diagnostics: list = []
        self.node.create_subscription(PredictedAgents, OBJECTS, self._append(self.objects), reliable, raw=True)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, lambda m: self._add(self.diagnostics, m), 100)

    def wait_connected(self, timeout: float = 30.0) -> None:
        super().wait_connected(timeout)
        end = time.monotonic() + timeout
        while self.node.count_publishers(OBJECTS) == 0 and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.2)

    def levels(self, since: int = 0) -> list[dict[str, int]]:
        """Per /diagnostics message from index `since`: status name (without the node prefix) -> level."""
        with self.lock:
            msgs = self.diagnostics[since:]
        return [{s.name.split(': ', 1)[1]: s.level[0] if isinstance(s.level, bytes) else int(s.level)
                 for s in m.status} for m in msgs]
