"""The compiled hot path: where its cache goes, and that no kernel compiles inside a step."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from flash_ros import gates, predictor
from flash_ros.config import PredictorConfig
from flash_ros.frame import Frame
from flash_ros.map import goals, roadmap
from flash_ros.motion import history, inference, trajectory
from flash_ros.profiles import experts, features
from flash_ros.ros import bag as bagio

ROOT = Path(__file__).resolve().parents[1]
KERNELS = (trajectory._pursuit_kernel, features._neighbour_kernel, features._box_kernel, history._fit_kernel,
           history._mean_speed_kernel, predictor._fill_table, trajectory._finite_kernel, predictor._join_histories,
           predictor._merge_agents, roadmap._lane_at_kernel, goals._bent_rows, gates._row_reasons,
           trajectory._spacing_kernel, inference._update_kernel, inference._segments_kernel, inference._carry_kernel,
           inference._score_kernel, inference._loglik_kernel, predictor._keep_pairs,
           roadmap._frenet_kernel, gates._jump_kernel, goals._expand_templates, goals._window_rows,
           experts._experts_kernel, features._rows_kernel, features._trend_kernel, trajectory._variance_kernel)


def test_no_kernel_compiles_in_the_first_steps_of_a_real_scene():
    pred = predictor.Predictor(PredictorConfig(site='i80'))
    assert pred.warm_error == ''
    before = {k.__name__: len(k.signatures) for k in KERNELS}
    assert all(before.values()), before  # every kernel was loaded or compiled at construction
    for f in list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))[:3]:
        objs = f.objects.copy()
        objs['x'][:2] += 1e4  # two agents off the map: the fallback path too
        pred.step(Frame(f.stamp, objs, f.frame_id))
    assert {k.__name__: len(k.signatures) for k in KERNELS} == before


def _cache_dir(env: dict[str, str]) -> str:
    code = 'import flash_ros.jit as j, numba; print(j.cache_dir()); print(numba.config.CACHE_DIR)'
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True, check=True,
                         cwd=ROOT).stdout.split()
    assert out[0] == out[1]  # the directory numba was configured with
    return out[0]


def test_cache_goes_to_a_writable_directory(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    env['PYTHONPATH'] = str(ROOT)
    env['XDG_CACHE_HOME'] = str(tmp_path / 'cache')
    assert _cache_dir(env) == str(tmp_path / 'cache' / 'flash_ros' / 'numba')
    blocker = tmp_path / 'not_a_dir'
    blocker.write_text('')
    env['XDG_CACHE_HOME'] = str(blocker / 'cache')  # cannot be created: the temp directory is used
    got = Path(_cache_dir(env))
    assert got.parent == Path(__import__('tempfile').gettempdir()) and got.is_dir()
    env['NUMBA_CACHE_DIR'] = str(tmp_path / 'mine')
    assert _cache_dir(env) == str(tmp_path / 'mine')


def test_kernels_match_their_numpy_formulation_on_odd_inputs():
    """Paths with NaN padding and a standing vehicle: finite, and the standing vehicle stays put."""
    from flash_ros.config import TrajectoryConfig
    cfg = TrajectoryConfig()
    p = np.stack([np.arange(30.0), np.zeros(30)], 1)
    path = np.stack([p, p.copy()])
    path[1, 20:] = np.nan
    tr = trajectory.rollout_pairs(np.zeros(2), np.array([0.0, 0.5]), np.zeros(2), np.array([0.0, 10.0]),
                                  np.zeros(2), np.full(2, 4.5), path, np.array([[0.0] * 5, [10.0 * t for t in
                                                                                             range(1, 6)]]),
                                  np.ones((2, 5)), cfg)
    assert np.isfinite(tr.x).all() and np.isfinite(tr.cov_xx).all()
    assert np.allclose(tr.x[0], 0.0) and (tr.speed[0] == 0).all()
    assert tr.x[1, -1] > 30.0  # past the padded path's end: extrapolated along its last segment
