"""The CAD facts the maps rely on (docs/map.md) still hold for the real geometry files."""

from __future__ import annotations

import numpy as np

from flash_ros.map.cadgeom import lane_offsets, report


def test_map_cad_us101_aux_lane_matches_layout(shared_ngsim):
    off = lane_offsets('us101', shared_ngsim / 'geometry')
    y, d = off['auxilliary']
    med = np.median(d[(y > 0) & (y < 2100)])
    parallel = y[np.abs(d - med) < 2.0]
    # SITES.md: auxiliary lane from about 525 to about 1330 ft (+- 30 ft)
    assert abs(parallel.min() - 525) < 60 and abs(parallel.max() - 1330) < 60
    # main-lane centre lines are 11-12 ft apart in the CAD (the local frame uses 12 ft)
    meds = [np.median(off[f'centerline{k}'][1]) for k in range(1, 6)]
    assert np.all((np.diff(meds) > 10.5) & (np.diff(meds) < 12.5))


def test_map_cad_i80_ramps(shared_ngsim):
    off = lane_offsets('i80', shared_ngsim / 'geometry')
    y, d = off['onramp']
    assert abs(y.min()) < 5.0 and 500 < y.max() < 600  # the on-ramp line starts at Local_Y 0 (the replica's origin)
    assert d[np.argmin(y)] > d[np.argmax(y)] + 15  # and converges towards lane 6
    yo, _ = off['offramp']
    assert yo.min() > 1650  # no off-ramp in the study area
    assert 'offramp' in report('i80', shared_ngsim / 'geometry')
