"""Benchmark: convert a full 15-minute replica file to a bag (targets: >= 100 k rows/s, peak RSS <= 1 GB).

    .venv/bin/python benchmarks/bench_data_convert.py [--input data/replica/trajectories-0750am-0805am.txt.gz]
                                                       [--site us101] [--repeat 3]

The conversion runs as the real console script in a child process (`python -m
flash_ros.cli.ngsim_to_bag`), so the figures include interpreter start-up, imports, the map
load and the bag write; peak RSS is the child's `ru_maxrss` from `os.wait4`. A second,
in-process pass times the stages (read+validate+smooth, frames+encode, bag write) and the codec
per frame. The 1-minute load average is printed beside every figure: on a shared 2-core
machine other jobs slow the run down, so the best of `--repeat` runs is reported as well.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_cli(src: Path, site: str, out: Path) -> tuple[float, float, float]:
    """(wall seconds, peak RSS MB, CPU seconds user+system) of one converter run in a child process."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, '-m', 'flash_ros.cli.ngsim_to_bag', '--site', site, '--no-progress',
                             '-o', str(out), str(src)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f'converter failed ({proc.returncode}):\n{err}')
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime


def stages(src: Path, out: Path) -> dict[str, float]:
    import numpy as np

    from flash_ros.data.ngsim import frames, read_ngsim
    from flash_ros.frame import OBJECT_DTYPE, Frame
    from flash_ros.ros import bag, codec

    t0 = time.perf_counter()
    tracks = read_ngsim(src)
    t1 = time.perf_counter()
    fr = list(frames(tracks.rows))
    blobs = [codec.encode_objects(f) for f in fr]
    t2 = time.perf_counter()
    shutil.rmtree(out, ignore_errors=True)
    bag.write_bag(out, iter(fr))
    t3 = time.perf_counter()
    obj = np.zeros(250, OBJECT_DTYPE)
    obj['id'] = np.arange(250)
    f250 = Frame(1.0, obj)
    b250 = codec.encode_objects(f250)
    k = 2000  # per-frame codec costs as CPU time (process_time): robust to other jobs on the machine
    t4 = time.process_time()
    for _ in range(k):
        codec.encode_objects(f250)
    t5 = time.process_time()
    for _ in range(k):
        codec.decode_objects(b250)
    t6 = time.process_time()
    return {'rows': len(tracks), 'frames': len(fr), 'bytes': sum(map(len, blobs)), 'read': t1 - t0,
            'encode': t2 - t1, 'write': t3 - t2, 'enc_us': (t5 - t4) / k * 1e6, 'dec_us': (t6 - t5) / k * 1e6}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--input', type=Path, default=ROOT / 'data/replica/trajectories-0750am-0805am.txt.gz')
    p.add_argument('--site', default='us101')
    p.add_argument('--repeat', type=int, default=3)
    p.add_argument('--out', type=Path, default=ROOT / 'out/bench_data')
    args = p.parse_args()
    if not args.input.exists():
        print(f'{args.input}: missing (run `make replica`)', file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    runs = []
    for i in range(args.repeat):
        load = os.getloadavg()[0]
        wall, rss, cpu = run_cli(args.input, args.site, args.out / 'cli_bag')
        runs.append((wall, rss, load, cpu))
        print(f'run {i + 1}: {wall:.2f} s wall, {cpu:.2f} s CPU, peak RSS {rss:.0f} MB, load average {load:.2f}')
    st = stages(args.input, args.out / 'stage_bag')
    rows = st['rows']
    best = min(runs)
    size = sum(f.stat().st_size for f in (args.out / 'cli_bag').rglob('*') if f.is_file()) / 1e6
    print(f'\ninput {args.input.name}: {rows} rows, {st["frames"]} frames (simulated replica, 2-core machine, CPU)')
    print(f'converter CLI, best of {len(runs)}: {best[0]:.2f} s = {rows / best[0]:,.0f} rows/s, '
          f'peak RSS {max(r[1] for r in runs):.0f} MB, bag {size:.1f} MB (zstd MCAP)')
    print('all runs: ' + ', '.join(f'{rows / w:,.0f} rows/s (load {ld:.1f})' for w, _, ld, _ in runs))
    cpu = min(r[3] for r in runs)
    print(f'CPU time (user+system) of the best run: {cpu:.2f} s = {rows / cpu:,.0f} rows per CPU-second')
    print(f'in-process stages: read+validate+smooth {st["read"]:.2f} s ({rows / st["read"]:,.0f} rows/s), '
          f'frames+encode {st["encode"]:.2f} s, bag write {st["write"]:.2f} s')
    print(f'codec, 250 objects, CPU time: encode {st["enc_us"]:.0f} us, decode {st["dec_us"]:.0f} us per frame')
    return 0


if __name__ == '__main__':
    sys.exit(main())
