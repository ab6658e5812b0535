"""Console script `build_maps`: write config/maps/<site>.xodr and <site>.osm (Lanelet2) from the site layouts.

    python -m flash_ros.cli.build_maps --geometry ../shared/ngsim/geometry --out config/maps

The maps are deterministic: the same code writes the same bytes, so the
committed files can be checked with `git diff` after a rebuild.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flash_ros.map.build import SITE_SPECS, build_site
from flash_ros.map.build_lanelet2 import build_site_lanelet2
from flash_ros.map.cadgeom import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='build_maps', description=__doc__.splitlines()[0])
    ap.add_argument('--geometry', type=Path, default=None,
                    help='NGSIM CAD geometry folder (../shared/ngsim/geometry): prints the facts the maps use')
    ap.add_argument('--out', type=Path, default=Path('config/maps'), help='output folder')
    ap.add_argument('--site', choices=sorted(SITE_SPECS), action='append', help='only this site (repeatable)')
    ap.add_argument('--format', choices=('xodr', 'osm', 'both'), default='both',
                    help='OpenDRIVE (.xodr), Lanelet2 (.osm, local_x / local_y nodes) or both (default)')
    args = ap.parse_args(argv)
    if args.geometry is not None and not args.geometry.is_dir():
        print(f'build_maps: geometry folder not found: {args.geometry}', file=sys.stderr)
        return 2
    for site in args.site or sorted(SITE_SPECS):
        if args.geometry is not None:
            print(report(site, args.geometry))
        if args.format in ('xodr', 'both'):
            print(f'wrote {build_site(site, args.out)}')
        if args.format in ('osm', 'both'):
            print(f'wrote {build_site_lanelet2(site, args.out)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
