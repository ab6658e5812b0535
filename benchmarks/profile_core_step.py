"""cProfile of `Predictor.step` at N agents (the bench_core_step scene), by phase and by function.

    .venv/bin/python benchmarks/profile_core_step.py [--agents 500] [--steps 20] [--top 25] [--kernels]

Runs bench_core_step's scene (simulated replica I-80 sample, N vehicles, 30 warm-up steps), then
profiles --steps steps on one pinned core. Prints the phases (cumulative time of the functions
that make up each, per step) and the functions with the most own time. `--kernels` profiles without
cProfile instead: every compiled kernel the step calls is wrapped by a timer (wall time of the pinned
core, the mean per step), the rest is Python and numpy between them.
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import importlib
import os
import pstats
import sys
import time
from pathlib import Path

for _v in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ[_v] = '1'

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'benchmarks'))

from bench_core_step import SAMPLE, WARMUP, superposed  # noqa: E402

from flash_ros.config import PredictorConfig  # noqa: E402
from flash_ros.data.ngsim import frames, read_ngsim  # noqa: E402
from flash_ros.frame import Frame  # noqa: E402
from flash_ros.predictor import Predictor  # noqa: E402

#: phase -> (file suffix, function name) whose cumulative time makes it up
PHASES = {
    'clean + forget': [('predictor.py', '_clean'), ('predictor.py', '_forget')],
    'history fit (kinematics)': [('history.py', 'kinematics')],
    'lane lookup (lane_at)': [('roadmap.py', 'lane_at')],
    'goal extraction': [('goals.py', 'extract_goals')],
    'features (profile_inputs)': [('features.py', 'profile_inputs')],
    'experts (ProfileModel.predict)': [('experts.py', 'predict')],
    'pure pursuit (rollout)': [('trajectory.py', 'rollout')],
    'inference (_infer)': [('predictor.py', '_infer')],
    'output table (_table)': [('predictor.py', '_table')],
    'state keeping (_remember)': [('predictor.py', '_remember')],
}


#: the modules whose compiled kernels `--kernels` times
KERNEL_MODULES = ('predictor', 'gates', 'map.goals', 'map.roadmap', 'profiles.features', 'profiles.experts',
                  'motion.trajectory', 'motion.inference', 'motion.history')


def time_kernels(pred: Predictor, seq: list[Frame]) -> None:
    """Step through `seq` with every module-level numba dispatcher of KERNEL_MODULES wrapped by a timer."""
    import numba

    spent = collections.defaultdict(float)

    def timed(fn, label):
        def run(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[label] += time.perf_counter() - t
        return run

    for name in KERNEL_MODULES:
        mod = importlib.import_module(f'flash_ros.{name}')
        for attr, obj in list(vars(mod).items()):
            if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.targetoptions.get('inline') != 'always':
                setattr(mod, attr, timed(obj, f'{name.split(".")[-1]}.{attr}'))
    steps = []
    for fr in seq:
        t = time.perf_counter()
        pred.step(fr)
        steps.append(time.perf_counter() - t)
    n = len(seq)
    step, kern = 1e3 * float(np.mean(steps)), 1e3 * sum(spent.values()) / n
    print(f'`Predictor.step`: {step:.2f} ms per step (mean of {n}); compiled kernels {kern:.2f}, Python and numpy '
          f'between them {step - kern:.2f}\n')
    print('| kernel | ms per step |\n|---|---|')
    for label, t in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f'| `{label}` | {1e3 * t / n:.3f} |')


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--agents', type=int, default=500)
    ap.add_argument('--steps', type=int, default=20)
    ap.add_argument('--top', type=int, default=25)
    ap.add_argument('--kernels', action='store_true', help='time each compiled kernel instead of cProfile')
    ap.add_argument('--shared', type=Path, default=ROOT.parent / 'shared' / 'ngsim')
    args = ap.parse_args(argv)
    if hasattr(os, 'sched_setaffinity'):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    all_frames = list(frames(read_ngsim(args.shared / SAMPLE, site='i80').rows))
    per_instant = min(f.objects.size for f in all_frames[:WARMUP + args.steps])
    seq = superposed(all_frames, 0, WARMUP + args.steps, int(np.ceil(args.agents / per_instant)))
    first = seq[WARMUP].objects
    chosen = np.sort(first['id'][np.argsort(first['x'])][:args.agents])
    seq = [Frame(f.stamp, f.objects[np.isin(f.objects['id'], chosen)]) for f in seq]
    pred = Predictor(PredictorConfig(site='i80'))
    for fr in seq[:WARMUP]:
        pred.step(fr)
    if args.kernels:
        print(f'{args.agents} agents, {seq[-1].objects.size} in the last frame, {args.steps} steps, load average '
              f'{os.getloadavg()[0]:.1f}\n')
        time_kernels(pred, seq[WARMUP:])
        return
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    for fr in seq[WARMUP:]:
        pred.step(fr)
    prof.disable()
    st = pstats.Stats(prof)
    n = args.steps
    cum = {}
    total = 0.0
    for (file, _, name), (_, _, _, ct, _) in st.stats.items():
        cum[(file, name)] = cum.get((file, name), 0.0) + ct
        if name == 'step' and file.endswith('predictor.py'):
            total = ct
    print(f'{args.agents} agents, {seq[-1].objects.size} in the last frame, {n} steps, cProfile CPU time '
          f'(profiler overhead included), load average {os.getloadavg()[0]:.1f}')
    print(f'\n`Predictor.step`: {1e3 * total / n:.2f} ms per step\n')
    print('| phase | ms per step | share |\n|---|---|---|')
    for phase, fns in PHASES.items():
        t = sum(v for (file, name), v in cum.items() for suf, fn in fns if file.endswith(suf) and name == fn)
        print(f'| {phase} | {1e3 * t / n:.2f} | {100 * t / max(total, 1e-12):.0f} % |')
    print(f'\nTop {args.top} functions by own time (ms per step, calls per step):\n')
    print('| function | own ms | cumulative ms | calls |\n|---|---|---|---|')
    rows = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:args.top]
    for (file, line, name), (_, nc, tt, ct, _) in rows:
        where = f'{Path(file).name}:{line}' if line else file
        print(f'| `{name}` ({where}) | {1e3 * tt / n:.2f} | {1e3 * ct / n:.2f} | {nc / n:.0f} |')


if __name__ == '__main__':
    main()
