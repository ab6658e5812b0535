"""Global_X/Y <-> map transform: the replica's frozen transforms and the per-file fit agree with its rows."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from flash_ros.map.build import local_to_map
from flash_ros.map.georef import REPLICA, GeorefError, GlobalTransform, fit_global_transform

SAMPLES = {'us101': 'sample-us101-0750am-0752am.txt.gz', 'i80': 'sample-i80-0400-0401.txt.gz'}


def _raw(path, n=20000):
    with gzip.open(path, 'rt') as fh:
        lines = [next(fh) for _ in range(n)]
    return np.loadtxt(lines, usecols=(4, 5, 6, 7))


@pytest.mark.parametrize('site', ['us101', 'i80'])
def test_map_georef_replica_transform_and_fit(site, shared_ngsim):
    lx, ly, gx, gy = _raw(shared_ngsim / 'replica' / SAMPLES[site]).T
    want = local_to_map(lx, ly)
    x, y = REPLICA[site].to_map(gx, gy)
    # Global_X/Y and Local_X/Y are each rounded to 0.001 ft in the file
    assert np.max(np.hypot(x - want[:, 0], y - want[:, 1])) < 0.002
    fit = fit_global_transform(want[:, 0], want[:, 1], gx, gy)
    assert fit.theta == pytest.approx(REPLICA[site].theta, abs=1e-6)
    assert fit.rms_ft < 0.002 and fit.n_rows == len(lx)
    back = fit.to_global(*fit.to_map(gx, gy))
    np.testing.assert_allclose(np.stack(back), np.stack([gx, gy]), atol=1e-6)


def test_map_georef_fit_rejects_degenerate():
    with pytest.raises(GeorefError, match='need >= 2'):
        fit_global_transform([1.0], [2.0], [3.0], [4.0])
    with pytest.raises(GeorefError, match='less than 10 m'):
        fit_global_transform([0.0, 1.0], [0.0, 0.0], [100.0, 103.0], [5.0, 5.0])


def test_map_georef_fit_ignores_missing_global():
    t = GlobalTransform(0.3, 1000.0, 2000.0)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 500, 50), rng.uniform(-20, 0, 50)
    gx, gy = t.to_global(x, y)
    gx[:5] = 0.0
    gy[:5] = 0.0
    fit = fit_global_transform(x, y, gx, gy)
    assert fit.n_rows == 45 and fit.theta == pytest.approx(0.3, abs=1e-9)
