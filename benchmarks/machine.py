"""What the benchmarks say about the machine itself: a speed probe of the core, and a process's page faults.

- `speed_probe()`: ms of two fixed compiled workloads on the calling thread, one in the L1 cache (the core) and
  one streaming 32 MB (the memory system): the same code on the same machine takes the same time unless the
  machine runs slower. Printed beside a benchmark's figures, it tells a slow minute of the VM from a slower
  change (docs/BENCHMARKS.md, "The machine").
- `fault_counter()`: a function giving this process's minor page faults (getrusage) since its previous call: a
  receiver that faults on every message is paying for its allocator, not for the sender.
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
    def kernel(a, passes, stride):
        s = 0.0
        for _ in range(passes):
            for i in range(0, a.size, stride):
                s += a[i] * 1.0000001 + 0.5
                a[i] = s * 1e-9
        return s

    return kernel


def speed_probe(repeats: int = 7) -> tuple[float, float]:
    """Median ms of the two probe workloads over `repeats` runs each (compiled first): (core, memory). Core: floating
    point on a 4 KB array (in the L1 cache: the core's speed); memory: the same work on every 8th element of 32 MB
    (one cache line each, beyond the L2 and the VM's share of the L3: the memory system's speed)."""
    import numpy as np

    kernel = _probe_kernel()
    out = []
    for size, passes, stride in ((512, _PROBE_PASSES, 1), (4 * 1024 * 1024, 4, 8)):
        a = np.linspace(0.0, 1.0, size)
        kernel(a, 1, stride)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            kernel(a, passes, stride)
            times.append(time.perf_counter() - t0)
        out.append(float(np.median(times)) * 1e3)
    return out[0], out[1]


def fault_counter():
    """A function returning this process's minor page faults since its previous call (the first call: since
    `fault_counter` was called)."""
    last = resource.getrusage(resource.RUSAGE_SELF).ru_minflt

    def since_last() -> int:
        nonlocal last
        now = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        count, last = now - last, now
        return count

    return since_last
