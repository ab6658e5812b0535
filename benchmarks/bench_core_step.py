"""Benchmark of `Predictor.step` on one core: scaling with the number of agents, broken down as
the paper's Table IV (data processing, motion profile prediction, Bayesian inference incl.
pure pursuit).

    .venv/bin/python benchmarks/bench_core_step.py [--agents 10 50 150 500 1000] [--steps 50] [--method flash]
        [--plot docs/img/core_scaling.png] [--gap 0.1] [--repeat 5]

Data: the committed *simulated replica* I-80 sample (../shared/ngsim/replica, 1 min, about
130-200 vehicles per frame). For N agents a fixed set of N vehicles is followed through
consecutive frames (30 warm-up steps so the histories and posteriors are filled, then
`--steps` timed steps). Counts above what one instant holds superpose the same sample at
instants 10 s apart (ids offset; 1000 agents: 6.2 s apart): a denser road than real, for scaling only. The process is
pinned to one core and BLAS to one thread. Prints a Markdown table: the phase columns are
medians of `Predictions.timings_ms` (wall clock), `wall min` the fastest step, `CPU time`
the median process CPU time of a step (less sensitive to other jobs on a shared machine).
`--gap S` sleeps S seconds before each step, as a node at 10 Hz idles between frames (default 0: steps
back to back, the caches warm from the step before). `--repeat K` runs the counts K times in turn and
also prints, per count, the run of median CPU time with the range (the plot draws those, with the range).
"""

from __future__ import annotations

import argparse
import os

for _v in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_v] = '1'

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from machine import speed_probe  # noqa: E402  (benchmarks/)

from flash_ros.config import PredictorConfig  # noqa: E402
from flash_ros.data.ngsim import frames, read_ngsim  # noqa: E402
from flash_ros.frame import Frame  # noqa: E402
from flash_ros.predictor import Predictor  # noqa: E402

SAMPLE = 'replica/sample-i80-0400-0401.txt.gz'
LAYER_SHIFT_S = 10.0
WARMUP = 30


def superposed(all_frames: list[Frame], start: int, count: int, layers: int) -> list[Frame]:
    """Frames start..start+count-1, each the union of `layers` instants LAYER_SHIFT_S apart (ids offset; closer
    when the sample is too short for that many layers)."""
    shift = int(round(LAYER_SHIFT_S / 0.1))
    if layers > 1:
        shift = min(shift, (len(all_frames) - start - count) // (layers - 1))
    out = []
    for k in range(start, start + count):
        parts = []
        for layer in range(layers):
            objs = all_frames[k + layer * shift].objects.copy()
            objs['id'] += np.uint32(100_000 * layer)
            parts.append(objs)
        out.append(Frame(all_frames[k].stamp, np.concatenate(parts)))
    return out


def run(n_agents: int, steps: int, method: str, all_frames: list[Frame], gap: float = 0.0) -> dict[str, float]:
    per_instant = min(f.objects.size for f in all_frames[:WARMUP + steps])
    layers = int(np.ceil(n_agents / per_instant))
    seq = superposed(all_frames, 0, WARMUP + steps, layers)
    first = seq[WARMUP].objects
    chosen = np.sort(first['id'][np.argsort(first['x'])][:n_agents])  # a contiguous stretch of road
    pred = Predictor(PredictorConfig(site='i80', method=method))
    rows, wall, cpu, counts = [], [], [], []
    for i, fr in enumerate(seq):
        fr = Frame(fr.stamp, fr.objects[np.isin(fr.objects['id'], chosen)])
        if gap > 0.0:
            time.sleep(gap)
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = pred.step(fr)
        dt = (time.perf_counter() - t0) * 1e3
        dc = (time.process_time() - c0) * 1e3
        if i >= WARMUP:
            rows.append(out.timings_ms)
            wall.append(dt)
            cpu.append(dc)
            counts.append(fr.objects.size)
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    med['wall_min'] = float(np.min(wall))
    med['cpu'] = float(np.median(cpu))
    med['agents'] = float(np.median(counts))
    med['pairs'] = out.table.size / max(int(round(pred.cfg.trajectory.horizon / pred.cfg.output_dt)), 1)
    return med


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--agents', type=int, nargs='+', default=[10, 50, 150, 500])
    ap.add_argument('--steps', type=int, default=50)
    ap.add_argument('--method', default='flash', choices=['flash', 'cv', 'da'])
    ap.add_argument('--shared', type=Path, default=ROOT.parent / 'shared' / 'ngsim')
    ap.add_argument('--plot', type=Path, help='also draw ms against agents, per phase, into this PNG')
    ap.add_argument('--gap', type=float, default=0.0, metavar='S', help='idle seconds before each step (default 0)')
    ap.add_argument('--repeat', type=int, default=1, metavar='K',
                    help='run the agent counts K times in turn; then also their median run, with the CPU range')
    args = ap.parse_args(argv)
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rows = read_ngsim(args.shared / SAMPLE, site='i80').rows
    all_frames = list(frames(rows))
    load = os.getloadavg()[0]
    print(f'method {args.method}, data: simulated replica {SAMPLE}, 1 core pinned, load average {load:.1f} '
          f'on {os.cpu_count()} cores, {args.steps} timed steps, {args.gap:g} s idle before each '
          f'(median ms; wall min = fastest step); machine probe {_probe()} (benchmarks/machine.py)')
    print('| agents | goal pairs | data processing | motion profiles | inference + pure pursuit | total | '
          'total per agent | wall min | CPU time |')
    print('|---|---|---|---|---|---|---|---|---|')
    runs: dict[int, list[dict]] = {n: [] for n in args.agents}
    for _ in range(max(args.repeat, 1)):  # in turn, so that a slow minute of the machine hits every count
        for n in args.agents:
            r = run(n, args.steps, args.method, all_frames, args.gap)
            runs[n].append(r)
            print(_row(r), flush=True)
    results = []
    for n in args.agents:  # per count the run of median CPU time, with the range over the runs
        by_cpu = sorted(runs[n], key=lambda r: r['cpu'])
        med = dict(by_cpu[(len(by_cpu) - 1) // 2])
        med['cpu_range'] = (by_cpu[0]['cpu'], by_cpu[-1]['cpu'])
        results.append(med)
    if args.repeat > 1:
        print(f'\nmedian run of {args.repeat} per count (CPU time range over the runs):')
        for r in results:
            print(_row(r, f" ({r['cpu_range'][0]:.2f}-{r['cpu_range'][1]:.2f})"))
    print(f'machine probe after: {_probe()}')
    if args.plot:
        runs_note = f', median of {args.repeat} runs' if args.repeat > 1 else ''
        plot(results, args.plot, f'load average {load:.1f}{runs_note}')


def _probe() -> str:
    core, memory = speed_probe()
    return f'core {core:.2f} ms, memory {memory:.2f} ms'


def _row(r: dict, cpu_note: str = '') -> str:
    return (f"| {r['agents']:.0f} | {r['pairs']:.0f} | {r['data']:.2f} | {r['profiles']:.2f} | "
            f"{r['inference']:.2f} | {r['total']:.2f} | {r['total'] / r['agents']:.3f} | {r['wall_min']:.2f} | "
            f"{r['cpu']:.2f}{cpu_note} |")


def plot(results: list[dict], out: Path, note: str) -> None:
    """Stacked phase medians (wall, one pinned core) and the median CPU time per step, against agents."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    agents = np.array([r['agents'] for r in results])
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    bottom = np.zeros(agents.size)
    for key, label in (('data', 'data processing'), ('profiles', 'motion profiles'),
                       ('inference', 'inference + pure pursuit')):
        val = np.array([r[key] for r in results])
        ax.fill_between(agents, bottom, bottom + val, step=None, alpha=0.6, label=label)
        bottom = bottom + val
    ax.plot(agents, [r['cpu'] for r in results], 'k.-', label='CPU time per step (median)')
    if any(r['cpu_range'][0] != r['cpu_range'][1] for r in results):  # more than one run
        lo, hi = np.array([r['cpu_range'] for r in results]).T
        cpu = np.array([r['cpu'] for r in results])
        ax.errorbar(agents, cpu, yerr=[cpu - lo, hi - cpu], fmt='none', ecolor='k', capsize=3, lw=0.8,
                    label='range over the runs')
    for n, target in ((10, 1.5), (150, 4.0), (500, 12.0)):
        ax.plot([n], [target], 'rx')
    ax.plot([], [], 'rx', label='targets')
    ax.set_xlabel('agents')
    ax.set_ylabel('ms per Predictor.step')
    ax.set_title(f'Predictor.step on one core (simulated replica I-80), {note}', fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)


if __name__ == '__main__':
    main()
