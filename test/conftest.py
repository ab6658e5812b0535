"""Test harness: isolates DDS so parallel runs and other machines' nodes never meet."""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')  # as flash_ros/__init__.py, before numpy loads
# pytest.ini makes a RuntimeWarning an error in this process; the node and CLI processes the tests start too
os.environ['PYTHONWARNINGS'] = ','.join(w for w in (os.environ.get('PYTHONWARNINGS'), 'error::RuntimeWarning') if w)
import random
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_NGSIM = Path(os.environ.get('FLASH_NGSIM_DIR', ROOT.parent / 'shared' / 'ngsim'))

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ['ROS_DOMAIN_ID'] = str(random.randint(1, 101))
os.environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='flash_ros_log_')
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')


@pytest.fixture(scope='session')
def shared_ngsim() -> Path:
    if not SHARED_NGSIM.is_dir():
        pytest.fail(f'NGSIM data folder not found: {SHARED_NGSIM} (set FLASH_NGSIM_DIR)')
    return SHARED_NGSIM


@pytest.fixture(scope='session')
def repo_root() -> Path:
    return ROOT
