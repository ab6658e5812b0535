"""Write test/rosdep_keys.txt: which of the keys our package.xml files use (plus EXTRA) exist in rosdistro.

    python test/rosdep_snapshot.py /path/to/rosdistro-checkout [--extra KEY ...]

A key exists when ROS 2 Jazzy releases a package of that name (jazzy/distribution.yaml) or rosdep's
rosdep/base.yaml or rosdep/python.yaml resolve it on Ubuntu noble. The snapshot names the rosdistro
commit; test_package.py checks every key of package.xml against it (keys only, no network).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import yaml
from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOT = ROOT / 'test' / 'rosdep_keys.txt'
PACKAGE_XMLS = (ROOT / 'package.xml', ROOT / 'interfaces' / 'flash_msgs' / 'package.xml')
EXTRA = ('lanelet2', 'python3-catkin-pkg')  # keys another part may use: the Lanelet2 reader, package tests


def package_keys() -> tuple[set[str], set[str]]:
    """(rosdep keys, the workspace's own package names) of PACKAGE_XMLS."""
    keys, own = set(), set()
    for path in PACKAGE_XMLS:
        pkg = parse_package(str(path))
        own.add(pkg.name)
        for deps in (pkg.build_depends, pkg.buildtool_depends, pkg.build_export_depends, pkg.exec_depends,
                     pkg.test_depends, pkg.doc_depends):
            keys.update(d.name for d in deps)
    return keys - own, own


def _noble(rule) -> bool:
    """True if a rosdep rule resolves on Ubuntu noble (a list, or a per-release dict with noble or '*')."""
    ubuntu = rule.get('ubuntu') if isinstance(rule, dict) else None
    if isinstance(ubuntu, dict):
        ubuntu = ubuntu.get('noble', ubuntu.get('*'))
    return bool(ubuntu)


def where(rosdistro: Path) -> dict[str, str]:
    """key -> 'jazzy' | 'base.yaml' | 'python.yaml' for every key rosdistro resolves on jazzy / noble."""
    found = {}
    dist = yaml.safe_load((rosdistro / 'jazzy' / 'distribution.yaml').read_text())
    for name, repo in dist['repositories'].items():
        release = repo.get('release')
        if release:
            found.update(dict.fromkeys(release.get('packages', [name]), 'jazzy'))
    for file in ('base.yaml', 'python.yaml'):
        for key, rule in yaml.safe_load((rosdistro / 'rosdep' / file).read_text()).items():
            if key not in found and _noble(rule):
                found[key] = file
    return found


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('rosdistro', type=Path, help='a checkout (or work tree) of github.com/ros/rosdistro')
    ap.add_argument('--extra', nargs='*', default=list(EXTRA), help='more keys to record')
    args = ap.parse_args(argv)
    commit = subprocess.run(['git', '-C', str(args.rosdistro), 'rev-parse', 'HEAD'], capture_output=True,
                            text=True).stdout.strip() or 'unknown'
    keys, _ = package_keys()
    known = where(args.rosdistro)
    missing = sorted(k for k in keys | set(args.extra) if k not in known)
    if missing:
        print(f'rosdep_snapshot: not in rosdistro {commit} (jazzy / noble): {missing}', file=sys.stderr)
        return 1
    lines = [f'# rosdep keys that resolve for ROS 2 Jazzy on Ubuntu noble, from ros/rosdistro commit {commit}',
             '# (jazzy/distribution.yaml, rosdep/base.yaml, rosdep/python.yaml); written by test/rosdep_snapshot.py',
             *(f'{k} {known[k]}' for k in sorted(keys | set(args.extra)))]
    SNAPSHOT.write_text('\n'.join(lines) + '\n')
    print(f'wrote {SNAPSHOT}: {len(lines) - 2} keys')
    return 0


if __name__ == '__main__':
    sys.exit(main())
