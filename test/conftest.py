"""Test harness: isolates DDS so parallel runs and other machines' nodes never meet."""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')  # as flash_ros/__init__.py, before numpy loads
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
