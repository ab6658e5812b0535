"""The installed `predictor` node as the node benchmarks run it: started from the colcon install, ready, measured.

Used by bench_node_latency, bench_node_soak and bench_node_hostile (after `source install/setup.sh`).
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path


def start(log_dir: Path, params: list[str], *, cmd: list[str] | None = None, env: dict[str, str] | None = None,
          timeout: float = 120.0) -> tuple[subprocess.Popen, Path, float]:
    """Start the installed node with its shipped params file plus `params` ('name:=value'); wait for 'ready:'.

    `cmd` replaces the executable (the same node code run another way, e.g. under timers). Returns the
    process, its log (a new file in `log_dir` per start) and the seconds from its start to its 'ready:' line.
    """
    from ament_index_python.packages import get_package_prefix

    prefix = Path(get_package_prefix('flash_ros'))
    exe = cmd or [str(prefix / 'lib' / 'flash_ros' / 'predictor')]
    args = [*exe, '--ros-args', '--params-file', str(prefix / 'share' / 'flash_ros' / 'config' / 'predictor.yaml')]
    for p in params:
        args += ['-p', p]
    log = log_dir / f'predictor-{len(list(log_dir.glob("predictor*.log")))}.log'
    t0 = time.monotonic()
    with open(log, 'wb') as out:
        proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)
    while 'ready:' not in log.read_text(errors='replace'):
        if proc.poll() is not None or time.monotonic() > t0 + timeout:
            raise SystemExit(f'predictor did not start:\n{log.read_text(errors="replace")}')
        time.sleep(0.01)
    return proc, log, time.monotonic() - t0


def status_mb(pid: int, key: str = 'VmRSS', default: float | None = None) -> float:
    """A memory field of /proc/<pid>/status (VmRSS, VmHWM) in MB; `default` if absent (None: raise)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith(key + ':'):
            return int(line.split()[1]) / 1024.0
    if default is None:
        raise RuntimeError(f'/proc/{pid}/status has no {key}')
    return default


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) the process has used."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
