"""flash_ros uses only public numpy API that the installed numpy has (1.26 in `make test-noble`, 2.x in `make test`).

Every `np.a.b` chain and every `from numpy.x import y` in flash_ros/ is resolved against the numpy this test
runs on, so a numpy-2-only or removed name fails here even on a code path no other test runs; a name with a
leading underscore (numpy's private modules, `np._core`) fails on any numpy.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import numpy as np
import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'flash_ros'


def _attribute_chain(node: ast.Attribute) -> list[str] | None:
    """['np', 'linalg', 'norm'] for np.linalg.norm; None if the chain does not start at a plain name."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    parts.append(node.id)
    return parts[::-1]


def numpy_uses(source: str) -> list[tuple[int, str]]:
    """(line, dotted name) of every numpy name a module's source uses: np./numpy. chains and numpy imports."""
    tree = ast.parse(source)
    aliases = {'np', 'numpy'}
    uses = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == 'numpy' or a.name.startswith('numpy.'):
                    uses.append((node.lineno, a.name))
                    if a.name == 'numpy':
                        aliases.add(a.asname or 'numpy')
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split('.')[0] == 'numpy':
            uses.extend((node.lineno, f'{node.module}.{a.name}') for a in node.names)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):  # np.linalg.norm also yields np.linalg: both must resolve
            chain = _attribute_chain(node)
            if chain and chain[0] in aliases:
                uses.append((node.lineno, '.'.join(['numpy'] + chain[1:])))
    return uses


def _resolve(dotted: str) -> object:
    parts = dotted.split('.')
    obj: object = np
    for i, part in enumerate(parts[1:], start=1):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            obj = importlib.import_module('.'.join(parts[:i + 1]))  # a submodule not loaded by `import numpy`
    return obj


def problems(source: str, where: str) -> list[str]:
    found = []
    for line, dotted in numpy_uses(source):
        private = [p for p in dotted.split('.') if p.startswith('_') and not (p.startswith('__') and p.endswith('__'))]
        if private:
            found.append(f'{where}:{line}: {dotted} is private numpy API')
            continue
        try:
            _resolve(dotted)
        except (AttributeError, ImportError):
            found.append(f'{where}:{line}: {dotted} does not exist in numpy {np.__version__}')
    return found


def test_flash_ros_uses_public_numpy_api_of_this_numpy():
    files = sorted(PACKAGE.rglob('*.py'))
    assert len(files) > 20, f'expected the flash_ros sources under {PACKAGE}'
    found, count = [], 0
    for path in files:
        src = path.read_text()
        found += problems(src, str(path.relative_to(PACKAGE.parent)))
        count += len(numpy_uses(src))
    assert count > 200, f'only {count} numpy uses found: the scan is broken'
    assert not found, '\n'.join(found)


@pytest.mark.parametrize('src, message', [
    ('import numpy as np\nf = np._core.umath.clip\n', 'numpy._core.umath.clip is private'),
    ('import numpy\nf = numpy.no_such_function_anywhere\n', 'numpy.no_such_function_anywhere does not exist'),
    ('from numpy._core import umath\n', 'numpy._core.umath is private'),
    ('from numpy.lib import no_such_thing\n', 'numpy.lib.no_such_thing does not exist'),
])
def test_the_scan_catches(src, message):
    assert any(message in p for p in problems(src, 'x.py')), problems(src, 'x.py')


def test_the_scan_accepts_public_names():
    src = 'import numpy as np\nfrom numpy.lib.stride_tricks import as_strided\ny = np.linalg.norm(np.zeros(3))\n'
    assert problems(src, 'x.py') == []


def test_compiled_clip_is_np_clip_bit_for_bit():
    """The kernels' scalar clip / minimum / maximum do what numpy's ufuncs do, NaNs and signed zeros included."""
    from flash_ros.jit import clip, maximum, minimum, njit

    @njit(cache=False)
    def run(x, lo, hi, out):
        for i in range(x.size):
            out[0, i] = clip(x[i], lo[i], hi[i])
            out[1, i] = maximum(x[i], lo[i])
            out[2, i] = minimum(x[i], hi[i])

    rng = np.random.default_rng(3)
    special = np.array([np.nan, -np.nan, np.inf, -np.inf, 0.0, -0.0, 1.0, -1.0])
    x = np.concatenate([rng.normal(size=500), special, special])
    lo = np.concatenate([rng.normal(size=500) - 0.5, np.zeros(8), -np.zeros(8)])  # x == lo at both zeros
    hi = lo + np.concatenate([np.abs(rng.normal(size=500)), special, np.ones(8)])
    out = np.empty((3, x.size))
    run(x, lo, hi, out)
    assert out[0].tobytes() == np.clip(x, lo, hi).tobytes()
    assert out[1].tobytes() == np.maximum(x, lo).tobytes()
    assert out[2].tobytes() == np.minimum(x, hi).tobytes()
