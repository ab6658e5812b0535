"""A DDS domain of one's own: for tests and the demo, so that two runs on one machine never meet.

Two runs on the same domain exchange each other's messages on the same topic names (two demos
answer each other's frames). `isolate` takes the first domain of DOMAINS that no other flash_ros
run holds (an exclusive lock file per domain, released when the process exits, even on a crash),
keeps discovery on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and sends ROS logs to a
temporary folder. Child processes (the node, replay) inherit it through the environment.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path

#: Domain ids to pick from (Fast DDS: 0-232 are valid; a few are left to the user's own runs).
DOMAINS = range(20, 121)
_held: list = []  # the open lock files: the domain stays ours while the process lives


def isolate(environ=os.environ, *, lock_dir: Path | None = None) -> int:
    """Set ROS_DOMAIN_ID (a free one), ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a temporary ROS_LOG_DIR."""
    folder = lock_dir or Path(tempfile.gettempdir()) / 'flash_ros_domains'
    folder.mkdir(parents=True, exist_ok=True)
    candidates = list(DOMAINS)
    random.shuffle(candidates)  # processes that start together do not all race for the same first id
    for domain in candidates:
        handle = open(folder / f'{domain}.lock', 'a')  # noqa: SIM115 - held until the process exits
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _held.append(handle)
        environ['ROS_DOMAIN_ID'] = str(domain)
        environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='flash_ros_log_')
        return domain
    raise RuntimeError(f'no free DDS domain in {DOMAINS.start}..{DOMAINS.stop - 1} (lock files in {folder})')
