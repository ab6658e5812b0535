"""Compiled kernels of the hot path (numba): one place that configures numba before it is imported.

Decisions:
- numba's `cache=True` writes compiled kernels next to their source (``__pycache__``), or, where the
  package is installed read-only, to the user cache; we point it at one writable directory ourselves so
  the node never fails or recompiles for want of one: ``$NUMBA_CACHE_DIR`` if the user set it, else
  ``$XDG_CACHE_HOME/flash_ros/numba`` (``~/.cache/flash_ros/numba``), else a directory under the system
  temporary directory. A cold cache costs a few seconds of compilation at the first
  `flash_ros.predictor.warm()`; a warm
  one loads in well under a second.
- `flash_ros.predictor.warm()` runs every kernel once on tiny inputs (compiles or loads them), so that no
  compilation lands in the node's first frame; `Predictor` calls it at construction.
- No fastmath: the kernels perform the same IEEE operations as the numpy formulation they replaced
  (test/test_core_reference_replay.py holds them to 1e-6 m of the recorded predictions).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f'.probe-{os.getpid()}'
        probe.write_bytes(b'')
        probe.unlink()
        return True
    except OSError:
        return False


def cache_dir() -> Path:
    """The directory numba caches the kernels in (chosen once, before numba is imported)."""
    given = os.environ.get('NUMBA_CACHE_DIR')
    if given:
        return Path(given)
    base = Path(os.environ.get('XDG_CACHE_HOME') or Path.home() / '.cache')
    for d in (base / 'flash_ros' / 'numba', Path(tempfile.gettempdir()) / f'flash_ros-numba-{os.getuid()}'):
        if _writable(d):
            return d
    return Path(tempfile.mkdtemp(prefix='flash_ros-numba-'))


if 'numba' not in __import__('sys').modules:
    os.environ['NUMBA_CACHE_DIR'] = str(cache_dir())
import numba  # noqa: E402

if not getattr(numba.config, 'CACHE_DIR', ''):  # numba imported before us: its config is read already
    numba.config.CACHE_DIR = str(cache_dir())


def njit(fn=None, **kw):
    """numba.njit with the project's options: cached, no fastmath, no parallel threads (one core per node)."""
    opts = {'cache': True, 'nogil': True, 'fastmath': False, 'error_model': 'numpy'}
    opts.update(kw)
    return numba.njit(**opts) if fn is None else numba.njit(**opts)(fn)


@njit(inline='always')
def maximum(a, b):
    """np.maximum on two scalars: a NaN on either side propagates, a tie (-0.0 against 0.0) gives b."""
    return a if (a > b or a != a) else b


@njit(inline='always')
def minimum(a, b):
    """np.minimum on two scalars: a NaN on either side propagates, a tie (-0.0 against 0.0) gives b."""
    return a if (a < b or a != a) else b


@njit(inline='always')
def clip(v, lo, hi):
    """np.clip on scalars: minimum(maximum(v, lo), hi), as numpy's clip loop computes it."""
    return minimum(maximum(v, lo), hi)


@njit(inline='always')
def pairwise_sum(a):
    """numpy's pairwise sum of a short (n <= 128) contiguous vector, as `a.sum()` and `.sum(axis=-1)` add:
    eight running sums, then the rest (np.add.reduceat of a segment is a[0] + pairwise_sum(a[1:]))."""
    n = a.size
    if n < 8:
        res = 0.0
        for j in range(n):
            res += a[j]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    j = 8
    while j < n - n % 8:
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        j += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while j < n:
        res += a[j]
        j += 1
    return res


@njit(inline='always')
def path_point(pts, nrm, own, row, nrow, shift, i, j):
    """Point j of path i of a TargetPaths given as its arrays (points, normals, own, row, normal_row, shift), as
    (x, y): the one formula of a shifted path point (the rollout, the goals' bend test, `TargetPaths.dense`). One
    return: numba inlines a many-return function into slow code (14x on a gather loop); a shift of 0 adds exactly
    0 to a finite point."""
    r = row[i]
    if r < 0:
        px, py = own[-1 - r, j, 0], own[-1 - r, j, 1]
    else:
        sh = shift[i]
        b = nrow[i] + j
        px = pts[r + j, 0] + nrm[b, 0] * sh
        py = pts[r + j, 1] + nrm[b, 1] * sh
    return px, py


@njit
def dense_paths(pts, nrm, own, row, nrow, shift, out):
    """out (m, P, 2): every point of every path (`path_point`)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j, 0], out[i, j, 1] = path_point(pts, nrm, own, row, nrow, shift, i, j)
