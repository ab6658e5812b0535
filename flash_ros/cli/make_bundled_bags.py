"""Build the sample bags shipped in `bags/` (the Makefile's `bags` target), all with `ngsim_to_bag`'s converter.

    python -m flash_ros.cli.make_bundled_bags --shared ../shared/ngsim --out bags [--replica data/replica]

- us101_replica_test_60s: simulated (SUMO replica, US-101 layout), test split, 780-840 s of 0750am-0805am
- i80_replica_test_60s: simulated (SUMO replica, I-80 layout), test split, 780-840 s of 0400-0415
- i80_real_scene: real NGSIM I-80 (4:00-4:15 pm file), the 10-s scene of 200 vehicles, every vehicle
- us101_real_test_leaders: real NGSIM US-101 subset (7:50-8:05 am), its test-split vehicles with each
  vehicle's leader reconstructed from Space_Headway (`ngsim_to_bag --leaders-from-headway`): the demo bag

The replica bags are cut from the full 15-minute replica files (`make replica`), because the
protocol's test split (Vehicle_ID > round(0.8 M), M the file's largest id) is only defined on
the whole file: in the window 780-840 s every vehicle on the road belongs to the test split,
so `--split test` keeps the complete scene (neighbours included). The output is deterministic
given the deterministic replica; the total must stay under MAX_TOTAL_MB.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flash_ros.cli.ngsim_to_bag import convert

MAX_TOTAL_MB = 10.0

REPLICA = (
    ('us101_replica_test_60s', 'us101', 'trajectories-0750am-0805am.txt.gz'),
    ('i80_replica_test_60s', 'i80', 'trajectories-0400-0415.txt.gz'),
)
WINDOW = (780.0, 60.0)
REAL = (('i80_real_scene', 'i80', 'i80/i80_0400-0415_scene_200veh_10s.csv.gz', {}, 'real NGSIM (US DOT / FHWA 2005) '
         'via SMARTS, see ../shared/ngsim/SOURCES.md; every trajectory is real but they start together (not one '
         'simultaneous scene)'),
        ('us101_real_test_leaders', 'us101', 'us101/us101_subset_0750am-0805am.csv.gz',
         {'split': 'test', 'leaders_from_headway': True}, 'real NGSIM US-101 subset (US DOT / FHWA 2005), the '
         'test-split vehicles; each vehicle\'s leader reconstructed from its Space_Headway (not in the file)'))


def folder_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob('*') if p.is_file()) / 1e6


def build(shared: Path, out: Path, replica: Path, log=print) -> dict[str, float]:
    sizes = {}
    for name, site, fname in REPLICA:
        src = replica / fname
        if not src.exists():
            raise FileNotFoundError(f'{src}: full replica file missing (run `make replica` first)')
        convert([src], out / name, site=site, split='test', start=WINDOW[0], duration=WINDOW[1], overwrite=True,
                data='simulated replica', description='SUMO replica on the NGSIM site layout, not NGSIM data '
                '(../shared/ngsim/replica/README.md)', progress=False, log=log)
        sizes[name] = folder_mb(out / name)
    for name, site, rel, opts, description in REAL:
        convert([shared / rel], out / name, site=site, overwrite=True, data='real NGSIM', description=description,
                progress=False, log=log, **opts)
        sizes[name] = folder_mb(out / name)
    total = sum(sizes.values())
    if total > MAX_TOTAL_MB:
        raise RuntimeError(f'bundled bags take {total:.1f} MB, above the {MAX_TOTAL_MB} MB budget')
    return sizes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog='make_bundled_bags', description=__doc__.split('\n\n')[0])
    p.add_argument('--shared', type=Path, required=True, help='../shared/ngsim')
    p.add_argument('--out', type=Path, required=True, help='bags/')
    p.add_argument('--replica', type=Path, default=Path('data/replica'), help='folder of the full replica files')
    args = p.parse_args(argv)
    try:
        sizes = build(args.shared, args.out, args.replica, log=lambda m: print(m, file=sys.stderr))
    except (FileNotFoundError, RuntimeError, ValueError) as exc:
        print(f'make_bundled_bags: error: {exc}', file=sys.stderr)
        return 1
    for name, mb in sizes.items():
        print(f'{args.out / name}: {mb:.2f} MB')
    print(f'total: {sum(sizes.values()):.2f} MB')
    return 0


if __name__ == '__main__':
    sys.exit(main())
