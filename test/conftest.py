"""Test harness: isolates DDS so parallel runs and other machines' nodes never meet.

`--without ros,torch` (the Noble run, `make test-noble`) skips the tests marked `ros` / `torch` (pytest.ini), each
reported as skipped with the reason, and fails the run unless tests of every ROS-free area passed. Without the
option nothing is skipped: a missing dependency fails its tests.
"""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')  # as flash_ros/__init__.py, before numpy loads
# pytest.ini makes a RuntimeWarning an error in this process; the node and CLI processes the tests start too
os.environ['PYTHONWARNINGS'] = ','.join(w for w in (os.environ.get('PYTHONWARNINGS'), 'error::RuntimeWarning') if w)
import sys
from pathlib import Path

import pytest

from flash_ros.ros.domain import isolate

ROOT = Path(__file__).resolve().parents[1]
SHARED_NGSIM = Path(os.environ.get('FLASH_NGSIM_DIR', ROOT.parent / 'shared' / 'ngsim'))

isolate()  # a DDS domain no other flash_ros run holds (test processes and their children inherit it)
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture(scope='session')
def shared_ngsim() -> Path:
    if not SHARED_NGSIM.is_dir():
        pytest.fail(f'NGSIM data folder not found: {SHARED_NGSIM} (set FLASH_NGSIM_DIR)')
    return SHARED_NGSIM


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return ROOT


#: The ROS-free areas the Noble run must cover: at least one passed test of each file-name prefix.
NOBLE_MUST_PASS = ('test_core_', 'test_map_', 'test_data_reader', 'test_data_bag', 'test_data_causal',
                   'test_eval_scoring', 'test_eval_cli', 'test_profiles_', 'test_numpy_api', 'test_cli_clashes')
WITHOUT_REASON = {
    'ros': 'needs the ROS 2 runtime (rclpy, colcon-built install/), not in this run: `make test` runs it',
    'torch': 'needs torch (training), not in this run: `make test` runs it',
}


def pytest_addoption(parser):
    parser.addoption('--without', default='', metavar='ros,torch',
                     help='skip (and report) the tests marked with these markers: this environment lacks them')


def _without(config) -> set[str]:
    names = {n.strip() for n in config.getoption('without').split(',') if n.strip()}
    unknown = names - set(WITHOUT_REASON)
    if unknown:
        raise pytest.UsageError(f'--without: unknown {sorted(unknown)} (choose from {", ".join(WITHOUT_REASON)})')
    return names


def pytest_collection_modifyitems(config, items):
    for name in _without(config):
        skip = pytest.mark.skip(reason=f'{name}: {WITHOUT_REASON[name]}')
        for item in items:
            if name in item.keywords:
                item.add_marker(skip)


_PASSED: set[str] = set()


def pytest_runtest_logreport(report):
    if report.when == 'call' and report.passed:
        _PASSED.add(Path(report.nodeid.split('::')[0]).name)


def pytest_sessionfinish(session, exitstatus):
    config = session.config
    whole = [Path(config.invocation_params.dir, a).resolve() for a in config.args] == [ROOT / 'test']
    if not _without(config) or exitstatus != 0 or config.getoption('collectonly') or not whole:
        return  # a run of a few files, or one that failed anyway
    missing = [p for p in NOBLE_MUST_PASS if not any(name.startswith(p) for name in _PASSED)]
    if missing:
        print(f'\nconftest: --without run passed no test of {missing}: the ROS-free suite did not run',
              file=sys.stderr)
        session.exitstatus = 1
