"""flash_ros: Flash motion prediction (Bayesian inverse planning + learned motion profiles).

Floors (docs/ARCHITECTURE.md, checked by test/test_layers.py), each importing only from below:
``frame``, ``config``, ``gates`` (ground); ``map``, ``profiles``, ``motion`` (peers); ``predictor`` (the
composer) with ``data`` beside it (no ROS); ``learning`` (training); ``ros`` (node, codecs, bags);
``evaluation``; ``cli``. Everything below ``ros`` is free of ROS.
"""

import os

# The predictor's matrix products are tiny (a few hundred rows through 64-32 layers): a
# multi-threaded BLAS spends more time waking threads than computing, and on a loaded 2-core
# machine it tripled the step time (67.9 -> 19.8 ms wall for 150 agents). One BLAS thread,
# unless the user chose otherwise. The variable covers numpy's OpenBLAS and scipy's (numba's
# np.dot in the experts kernel calls scipy's), so this must run before either is first imported.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

__version__ = '0.1.0'
