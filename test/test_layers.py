"""The floors of docs/ARCHITECTURE.md, from the real imports: no module imports from a higher floor or a peer.

Every `import` / `from ... import` of flash_ros in every module (top level and inside functions) is read with
`ast`. A module may import its own subpackage, and the floors strictly below its own. `data/` speaks no ROS.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'flash_ros'

#: unit (a top-level module or subpackage of flash_ros) -> floor; the same floor means peers, which never meet
FLOORS = {
    '__init__': 0, 'config': 0, 'frame': 0, 'gates': 0, 'jit': 0,  # ground: shared types and helpers
    'map': 1, 'profiles': 1, 'motion': 1,  # peers: the lane graph, the motion profiles, trajectories + inference
    'predictor': 2, 'data': 2,  # the one composer; the ROS-free data layer beside it
    'learning': 3,  # training the experts from recordings
    'ros': 4,  # node, codecs, bags: everything that speaks ROS
    'evaluation': 5,
    'cli': 6,
}
#: ground-floor units may use each other (gates reads frame and config)
GROUND = {u for u, f in FLOORS.items() if f == 0}
ROS_MODULES = ('rclpy', 'rosbags', 'mcap', 'mcap_ros2', 'std_msgs', 'sensor_msgs', 'geometry_msgs',
               'visualization_msgs', 'diagnostic_msgs', 'builtin_interfaces', 'rosgraph_msgs', 'flash_msgs',
               'autoware_perception_msgs', 'ament_index_python')


def unit_of(module: str) -> str:
    """'flash_ros.map.goals' -> 'map'; 'flash_ros.frame' -> 'frame'; 'flash_ros' -> '__init__'."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else '__init__'


def modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(PACKAGE.rglob('*.py')):
        rel = path.relative_to(PACKAGE.parent).with_suffix('')
        name = '.'.join(rel.parts[:-1] if rel.name == '__init__' else rel.parts)
        out.append((name, path))
    return out


def imports(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported module) of every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text(), str(path))
    package = module if path.name == '__init__.py' else module.rsplit('.', 1)[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - node.level + 1]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ''
            if target == 'flash_ros':  # `from flash_ros import frame` imports the unit `frame`
                out += [(node.lineno, f'flash_ros.{a.name}') for a in node.names]
            else:
                out.append((node.lineno, target))
    return out


def violations() -> list[str]:
    bad = []
    for module, path in modules():
        unit = unit_of(module)
        if unit not in FLOORS:
            bad.append(f'{path}: unit {unit!r} has no floor in test_layers.FLOORS')
            continue
        for line, target in imports(path, module):
            if target.split('.')[0] in ROS_MODULES and unit == 'data':
                bad.append(f'{path}:{line}: data/ imports {target} (ROS)')
            if not target.startswith('flash_ros.'):
                continue
            other = unit_of(target)
            if other == unit or other not in FLOORS:
                continue
            if FLOORS[other] > FLOORS[unit]:
                bad.append(f'{path}:{line}: {module} (floor {FLOORS[unit]}) imports {target} (floor {FLOORS[other]})')
            elif FLOORS[other] == FLOORS[unit] and not (unit in GROUND and other in GROUND):
                bad.append(f'{path}:{line}: {module} imports its peer {target} (floor {FLOORS[unit]})')
    return bad


def test_every_unit_has_a_floor():
    units = {unit_of(m) for m, _ in modules()}
    assert units <= set(FLOORS), sorted(units - set(FLOORS))
    assert {'frame', 'map', 'profiles', 'motion', 'predictor', 'data', 'ros'} <= units


def test_no_module_imports_from_a_higher_floor_or_a_peer():
    assert violations() == []


def test_the_checker_sees_an_upward_import(tmp_path, monkeypatch):
    """The rule is live: an upward import, a peer import and a ROS import in data/ are each reported."""
    fake = tmp_path / 'flash_ros'
    for rel, text in {
        '__init__.py': '',
        'frame.py': 'from flash_ros.predictor import Predictor\n',  # ground -> composer: upward
        'map/__init__.py': '',
        'map/goals.py': 'def f():\n    from flash_ros.motion import trajectory\n',  # peer, inside a function
        'motion/__init__.py': '',
        'motion/trajectory.py': 'from ..frame import MAP_FRAME\n',  # downward, relative: fine
        'predictor.py': '',
        'data/__init__.py': '',
        'data/ngsim.py': 'import rosbags\n',
    }.items():
        (fake / rel).parent.mkdir(parents=True, exist_ok=True)
        (fake / rel).write_text(text)
    monkeypatch.setattr(__import__(__name__), 'PACKAGE', fake)
    found = violations()
    assert len(found) == 3, found
    assert any('frame' in v and 'floor 2' in v for v in found)
    assert any('peer flash_ros.motion' in v for v in found)
    assert any('data/ imports rosbags' in v for v in found)


@pytest.mark.parametrize('unit', sorted(set(FLOORS) - {'__init__'}))
def test_the_architecture_drawing_names_every_unit(unit):
    page = (PACKAGE.parent / 'docs' / 'ARCHITECTURE.md').read_text()
    drawing = page.split('```', 2)[1]  # the first code block: the drawing of the floors
    assert unit in drawing, f'docs/ARCHITECTURE.md: the drawing does not name {unit}'
