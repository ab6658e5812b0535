"""Benchmark: batched motion-profile inference (numpy vs torch) and feature extraction per frame.

    .venv/bin/python benchmarks/bench_profiles_inference.py

Rows are real (agent, goal) pairs of frames of the committed US-101 replica sample
(simulated), routed by `profile_inputs`, so the mix of experts is the node's.
Prints a Markdown table; the figures go to docs/BENCHMARKS.md (## profiles).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import FeatureConfig, GoalConfig  # noqa: E402
from flash_ros.data.ngsim import frame_groups, read_ngsim  # noqa: E402
from flash_ros.frame import AgentState  # noqa: E402
from flash_ros.learning.samples import track_state  # noqa: E402
from flash_ros.map.goals import extract_goals  # noqa: E402
from flash_ros.map.roadmap import RoadMap  # noqa: E402
from flash_ros.profiles.experts import ProfileModel  # noqa: E402
from flash_ros.profiles.features import profile_inputs  # noqa: E402
from flash_ros.profiles.layout import ProfileInputs  # noqa: E402

SAMPLE = Path(os.environ.get('FLASH_NGSIM_DIR', ROOT.parent / 'shared' / 'ngsim')) / 'replica' / \
    'sample-us101-0750am-0752am.txt.gz'


def frames(n_frames=20):
    rows = read_ngsim(SAMPLE, site='us101').rows
    rm = RoadMap.for_site('us101')
    state = track_state(rows)
    speed, accel, yaw = state.speed, state.accel, state.yaw
    order, starts = frame_groups(rows)
    ends = np.r_[starts[1:], order.size]
    picks = np.linspace(starts.size // 3, starts.size - 1, n_frames).astype(int)
    out = []
    for g in picks:
        mem = order[starts[g]:ends[g]]
        agents = AgentState(id=rows['vehicle'][mem].astype(np.uint32), x=rows['x'][mem], y=rows['y'][mem],
                            yaw=yaw[mem], speed=speed[mem], accel=accel[mem],
                            length=rows['length'][mem].astype(float), width=rows['width'][mem].astype(float),
                            cls=rows['cls'][mem], lane=rm.lane_at(rows['x'][mem], rows['y'][mem], yaw[mem]))
        out.append((agents, extract_goals(rm, agents, GoalConfig())))
    return rm, out


def timeit(fn, reps):
    fn()
    t = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t)), 1e3 * float(np.percentile(t, 90))


def torch_predictor(model):
    """The same collection as torch modules (float32), for the numpy-vs-torch choice."""
    import torch

    torch.set_num_threads(1)
    nets = []
    for e in model.experts:  # the layers with the input normalisation folded into the first, as the kernel runs them
        nets.append([(torch.tensor(w, dtype=torch.float32), torch.tensor(b, dtype=torch.float32))
                     for w, b in e._layers])
    heads = max(net[-1][0].shape[1] for net in nets)

    def predict(inputs: ProfileInputs):
        x = torch.from_numpy(inputs.x)
        out = torch.zeros(len(inputs), heads)
        ex = torch.from_numpy(inputs.expert)
        with torch.no_grad():
            for i in torch.unique(ex).tolist():
                rows = (ex == i).nonzero().squeeze(1)
                h = x[rows][:, torch.from_numpy(model.experts[i]._cols)]
                for w, b in nets[i][:-1]:
                    h = torch.relu(h @ w + b)
                w, b = nets[i][-1]
                out[rows, :w.shape[1]] = h @ w + b
        return out

    return predict


def main():
    model = ProfileModel.load()
    rm, fr = frames()
    cfg = FeatureConfig()
    feats = [profile_inputs(a, g, rm, cfg) for a, g in fr]
    pool = ProfileInputs.concat(feats)
    rng = np.random.default_rng(0)
    tp = torch_predictor(model)
    print(f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; model {model.source}')
    print('| rows | experts used | numpy predict ms (median / p90) | torch forward ms (median / p90) |')
    print('|---|---|---|---|')
    for n in (10, 50, 200, 500):
        sel = rng.choice(len(pool), n, replace=n > len(pool))
        inp = pool.take(sel)
        a = timeit(lambda inp=inp: model.predict(inp), 300)
        b = timeit(lambda inp=inp: tp(inp), 300)
        print(f'| {n} | {len(np.unique(inp.expert))} | {a[0]:.3f} / {a[1]:.3f} | {b[0]:.3f} / {b[1]:.3f} |')
    # worst case: 200 rows spread over all 20 experts
    inp = pool.take(rng.choice(len(pool), 200))
    inp.expert = np.arange(200) % 20
    a = timeit(lambda: model.predict(inp), 300)
    print(f'| 200 (all 20 experts) | 20 | {a[0]:.3f} / {a[1]:.3f} | - |')
    n_agents = np.mean([len(a) for a, _ in fr])
    n_goals = np.mean([len(g) for _, g in fr])
    t = [timeit(lambda a=a, g=g: profile_inputs(a, g, rm, cfg), 30)[0] for a, g in fr]
    print(f'\nprofile_inputs per frame: median {np.median(t):.2f} ms over {len(fr)} frames '
          f'({n_agents:.0f} agents, {n_goals:.0f} goal rows on average)')


if __name__ == '__main__':
    main()
