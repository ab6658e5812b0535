"""Record (or check) the reference replay: what `Predictor.step` predicts on two fixed scenes.

    .venv/bin/python benchmarks/record_reference_replay.py [--out test/data/reference_replay.npz]
    .venv/bin/python benchmarks/record_reference_replay.py --check   # compare today's code with the file

Scenes: `i80` = **real NGSIM** I-80 (bags/i80_real_scene, all 200 vehicles, 101 frames, site i80);
`us101` = the **simulated replica** sample the tests use (../shared/ngsim/replica/
sample-us101-0750am-0752am.txt.gz, its first 300 frames, site us101). Recorded per scene:
- every frame: the posterior of every (agent, goal) pair (pair keys + float64 probabilities);
- every second frame: each agent's most likely goal and its x / y at 1, 3 and 5 s;
- at one frame (FULL): every pair's x and y at all 51 trajectory steps and cov_xx, cov_xy, cov_yy at every
  fifth step (float64; about 3 MB in all).
The recording depends on the shipped expert weights (flash_ros/models): their hash is stored and the
equality test (test/test_core_reference_replay.py) says so when they changed. Re-record only when a
change of the predictions is intended.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import PredictorConfig  # noqa: E402
from flash_ros.predictor import Predictor  # noqa: E402

OUT = ROOT / 'test' / 'data' / 'reference_replay.npz'
MODELS = ROOT / 'flash_ros' / 'models'
SCENES = ('i80', 'us101')
#: frames (index in the scene) whose full trajectories and covariances are stored
FULL = {'i80': (100,), 'us101': (299,)}
US101_SAMPLE = 'replica/sample-us101-0750am-0752am.txt.gz'
US101_FRAMES = 300
#: columns (trajectory steps) of the most likely goal stored every second frame: 1, 3, 5 s
ML_STEPS = np.array([10, 30, 50])
#: trajectory steps of the covariances stored at the FULL frames
COV_STEPS = slice(0, None, 5)


def models_hash(models: Path = MODELS) -> str:
    """sha256 over the names and bytes of the shipped model files (weights, cards, baselines, calibration)."""
    h = hashlib.sha256()
    for p in sorted(models.iterdir()):
        if p.is_file() and p.suffix in ('.npz', '.json'):
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def scene_frames(scene: str, shared: Path):
    if scene == 'i80':
        from flash_ros.ros import bag as bagio
        return list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))
    from flash_ros.data.ngsim import frames, read_ngsim
    rows = read_ngsim(shared / US101_SAMPLE, site='us101').rows
    out = []
    for fr in frames(rows):
        out.append(fr)
        if len(out) == US101_FRAMES:
            break
    return out


def replay(scene: str, shared: Path) -> dict[str, np.ndarray]:
    """Arrays of one scene, keyed '<scene>/<name>'."""
    pred = Predictor(PredictorConfig(site=scene))
    keys, prob, n_pairs, ml_id, ml_goal, ml_x, ml_y, n_agents = [], [], [], [], [], [], [], []
    full = {}
    for i, fr in enumerate(scene_frames(scene, shared)):
        out = pred.step(fr)
        k, traj = pred.last_trajectories
        t = out.table
        # posterior per pair: the table's probability column, one per pair (rows ordered by id, goal, t)
        steps = int(round(pred.cfg.trajectory.horizon / pred.cfg.output_dt))
        p = t['probability'][::steps].astype(np.float64) if t.size else np.zeros(0)
        # the float64 posterior of the stored pairs (the table holds float32)
        p64 = np.array([pred._pairs.prob[np.searchsorted(pred._pairs.keys, kk)] for kk in k]) if k.size else p
        assert p64.size == p.size
        keys.append(k)
        prob.append(p64)
        n_pairs.append(k.size)
        agent = (k >> np.uint64(32)).astype(np.uint32)
        starts = np.flatnonzero(np.r_[True, agent[1:] != agent[:-1]]) if k.size else np.zeros(0, np.int64)
        best = starts + np.array([np.argmax(p64[s:e]) for s, e in zip(starts, np.r_[starts[1:], k.size], strict=True)],
                                 dtype=np.int64)
        if i in FULL[scene]:
            for name in ('x', 'y', 'cov_xx', 'cov_xy', 'cov_yy'):
                v = getattr(traj, name) if name in ('x', 'y') else getattr(traj, name)[:, COV_STEPS]
                full[f'{scene}/full{i}/{name}'] = v + (pred._origin[0] if name == 'x' else
                                                       pred._origin[1] if name == 'y' else 0.0)
            full[f'{scene}/full{i}/keys'] = k
        if i % 2:
            continue
        ml_id.append(agent[best])
        ml_goal.append((k[best] & np.uint64(0xFFFFFFFF)).astype(np.uint32))
        ml_x.append(traj.x[best][:, ML_STEPS] + pred._origin[0])
        ml_y.append(traj.y[best][:, ML_STEPS] + pred._origin[1])
        n_agents.append(best.size)
    arr = {f'{scene}/keys': np.concatenate(keys), f'{scene}/prob': np.concatenate(prob),
           f'{scene}/n_pairs': np.array(n_pairs), f'{scene}/ml_id': np.concatenate(ml_id),
           f'{scene}/ml_goal': np.concatenate(ml_goal), f'{scene}/ml_x': np.concatenate(ml_x),
           f'{scene}/ml_y': np.concatenate(ml_y), f'{scene}/n_agents': np.array(n_agents)}
    arr.update(full)
    return arr


def record(shared: Path) -> dict[str, np.ndarray]:
    import subprocess
    arr = {'models_sha256': np.array(models_hash())}
    try:
        arr['commit'] = np.array(subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                                                text=True, check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        arr['commit'] = np.array('unknown')
    for scene in SCENES:
        arr.update(replay(scene, shared))
    return arr


def compare(ref, new: dict[str, np.ndarray], *, tol_m: float = 1e-6, tol_p: float = 1e-9) -> list[str]:
    """Differences between a recorded replay and a new one, as messages (empty: equal within tolerance)."""
    bad = []
    for name in sorted(k for k in ref.files if '/' in k):
        a, b = ref[name], new.get(name)
        if b is None or a.shape != b.shape:
            bad.append(f'{name}: shape {a.shape} recorded, {None if b is None else b.shape} now')
            continue
        if a.dtype.kind in 'ui':
            if not np.array_equal(a, b):
                bad.append(f'{name}: {int((a != b).sum())} of {a.size} values differ')
            continue
        tol = tol_p if name.endswith('/prob') else tol_m
        err = np.abs(a - b)
        same_nan = np.isnan(a) & np.isnan(b)
        worst = float(np.max(np.where(same_nan, 0.0, err))) if a.size else 0.0
        if not worst <= tol:
            bad.append(f'{name}: max |difference| {worst:.3g} > {tol:g}')
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=OUT)
    ap.add_argument('--shared', type=Path, default=ROOT.parent / 'shared' / 'ngsim')
    ap.add_argument('--check', action='store_true', help='compare today\'s predictions with --out instead')
    args = ap.parse_args(argv)
    if args.check:
        ref = np.load(args.out)
        if str(ref['models_sha256']) != models_hash():
            print('the shipped expert weights changed since the recording: re-record it', file=sys.stderr)
            return 2
        bad = compare(ref, record(args.shared))
        print('\n'.join(bad) if bad else f'equal to {args.out} (recorded at {ref["commit"]})')
        return 1 if bad else 0
    arr = record(args.shared)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arr)
    print(f'{args.out}: {args.out.stat().st_size / 1e6:.2f} MB, commit {arr["commit"]}, '
          f'models {arr["models_sha256"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
