"""What the benchmarks say about the machine itself: a speed probe of the core, and a process's page faults.

- `speed_probe()`: ms of a fixed compiled workload (floating-point work on a 4 KB array, one dependency chain
  and independent updates) on the calling thread: the same code on the same machine takes the same time
  unless the machine runs slower. On the project's 2-core VM it takes 0.6-0.7 ms in fast minutes and up to
  0.85 in slow ones, while the code under test slows by the same factor (docs/BENCHMARKS.md, "The machine");
  printed beside a benchmark's figures, it tells a slow minute from a slower change.
- `minor_faults()`: this process's minor page faults so far (getrusage): a receiver that faults on every
  message is paying for its allocator, not for the sender.
"""

from __future__ import annotations

import resource
import time
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_PROBE_PASSES = 2000


@cache
def _probe_kernel():
    """The probe, compiled on first use (numba is imported here, not at import: a receiver that counts its
    faults must not have its heap moved by what it imports)."""
    import sys

    sys.path.insert(0, str(ROOT))
    from flash_ros.jit import njit

    @njit
    def kernel(a, passes):
        s = 0.0
        for _ in range(passes):
            for i in range(a.size):
                s += a[i] * 1.0000001 + 0.5
                a[i] = s * 1e-9
        return s

    return kernel


def speed_probe(repeats: int = 7) -> float:
    """Median ms of the probe workload (floating point on a 4 KB array: the L1 cache, so the core's speed and not
    the memory's) over `repeats` runs, compiled first."""
    import numpy as np

    kernel = _probe_kernel()
    a = np.linspace(0.0, 1.0, 512)
    kernel(a, 1)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        kernel(a, _PROBE_PASSES)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def minor_faults() -> int:
    """Minor page faults of this process so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
