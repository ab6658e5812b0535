"""The node keeps the memory of a frame's large blocks for the next frame (`node.keep_heap`, glibc).

A block of a few MB, freed and asked for again, must come back without new page faults once the
heap is kept; with glibc's defaults the second request maps fresh pages. Each case runs in a child
process, since malloc's settings are process-wide. The user's own malloc settings are left alone.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from flash_ros.ros.node import MALLOC_USER_SETTINGS, keep_heap

pytestmark = pytest.mark.ros

_CHILD = """
import resource, sys
from flash_ros.ros.node import keep_heap
said = keep_heap() if sys.argv[1] == 'keep' else 'defaults'
faults = []
for _ in range(4):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    block = bytearray(8 << 20)  # zero-filled: every page touched
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
    del block
print(said)
print(*faults)
"""


def _faults(mode: str) -> tuple[str, list[int]]:
    env = {k: v for k, v in os.environ.items() if k not in MALLOC_USER_SETTINGS}
    out = subprocess.run([sys.executable, '-c', _CHILD, mode], check=True, capture_output=True, text=True, env=env,
                         timeout=60).stdout.splitlines()
    return out[0], [int(v) for v in out[1].split()]


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='glibc malloc')
def test_a_kept_heap_serves_the_next_frame_without_page_faults():
    said, kept = _faults('keep')
    assert said.startswith('heap kept'), said
    _, default = _faults('defaults')
    pages = (8 << 20) // os.sysconf('SC_PAGE_SIZE')
    assert kept[0] > pages // 2 and default[0] > pages // 2  # the first block is new memory either way
    assert max(kept[1:]) < pages // 20, kept  # then it is reused
    assert default[1] > pages // 2, default  # glibc's defaults map the second one fresh


def test_the_users_malloc_settings_are_left_alone():
    said = keep_heap({'MALLOC_TRIM_THRESHOLD_': '1000000'})
    assert said == 'user malloc settings (MALLOC_TRIM_THRESHOLD_)'
