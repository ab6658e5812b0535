"""Protocol of ../shared/ngsim/BENCHMARK_PROTOCOL.md: split, windows, labels and metrics."""

import numpy as np
import pytest

from flash_ros.data import protocol as P

ROW_DTYPE = np.dtype([('period', '<i4'), ('vehicle', '<i4'), ('frame', '<i4'), ('t', '<f8'),
                      ('x', '<f8'), ('y', '<f8'), ('lane', '<i2')])


def make_rows(tracks):
    """tracks: list of (period, vehicle, first_frame, n_frames, lanes or None)."""
    parts = []
    for period, vehicle, f0, n, lanes in tracks:
        r = np.zeros(n, ROW_DTYPE)
        r['period'], r['vehicle'] = period, vehicle
        r['frame'] = np.arange(f0, f0 + n)
        r['t'] = r['frame'] / 10.0
        r['x'] = 10.0 * r['t'] + vehicle
        r['y'] = -vehicle * 3.7
        r['lane'] = 1 if lanes is None else lanes
        parts.append(r)
    return np.concatenate(parts)


def test_matlab_round_is_half_away_from_zero():
    x = np.array([0.5, 1.5, 2.5, -0.5, -2.5, 2.4999, 3.5])
    assert P.matlab_round(x).tolist() == [1.0, 2.0, 3.0, -1.0, -3.0, 2.0, 4.0]
    # numpy would round 2.5 to 2 (the reason this function exists)
    assert np.round(2.5) == 2.0


def test_split_boundaries_use_matlab_round():
    names = P.split_of(np.arange(1, 16), 15)
    # round(10.5) = 11 (banker's would give 10), round(12) = 12
    assert names[10] == 'train'  # vehicle 11
    assert names[11] == 'val'  # vehicle 12
    assert names[12] == 'test'  # vehicle 13
    assert (names[:11] == 'train').all() and (names[12:] == 'test').all()


def test_split_of_one_vehicle_does_not_depend_on_other_files():
    rows_a = make_rows([(0, v, 1, 5, None) for v in (1, 50, 90, 100)])
    rows_b = make_rows([(1, v, 1, 5, None) for v in (1, 2, 3, 1000)])
    alone = P.row_split_code(rows_a)
    together = P.row_split_code(np.concatenate([rows_a, rows_b]))
    assert (together[:rows_a.size] == alone).all()
    assert P.SPLITS[alone[-1]] == 'test' and P.SPLITS[alone[0]] == 'train'
    # file b's vehicle 3 is train with M = 1000, not test as it would be with M = 100
    assert P.SPLITS[together[rows_a.size + 10]] == 'train'


def test_windows_need_30_history_and_one_future_frame():
    rows = make_rows([(0, 7, 100, 40, None), (0, 8, 100, 30, None), (0, 9, 5, 31, None)])
    idx = P.windows(rows)
    frames = rows['frame'][idx]
    vehicles = rows['vehicle'][idx]
    # vehicle 7: frames 130..138 (139 is last, no future); vehicle 8: none; vehicle 9: 35 is last -> none
    assert vehicles.tolist() == [7] * 9
    assert frames.tolist() == list(range(130, 139))


def test_windows_stride_and_split_from_labels():
    rows = make_rows([(0, 1, 1, 80, None), (0, 2, 1, 80, None)])
    idx = P.windows(rows, stride=10)
    assert (rows['frame'][idx] % 10 == 0).all()
    # frames 31..79 are windows of each 80-frame track; stride 10 keeps 40, 50, 60, 70 of both
    assert rows['frame'][idx].tolist() == [40, 50, 60, 70] * 2
    labels = np.where(rows['vehicle'] == 2, 'test', 'train')
    test_idx = P.windows(rows, 'test', stride=10, labels=labels)
    assert (rows['vehicle'][test_idx] == 2).all() and test_idx.size == idx.size // 2
    with pytest.raises(P.ProtocolError, match='split must be one of'):
        P.windows(rows, 'testing')


def test_windows_reject_unsorted_rows():
    rows = make_rows([(0, 2, 1, 40, None), (0, 1, 1, 40, None)])
    rows = rows[::-1]
    with pytest.raises(P.ProtocolError, match='sorted'):
        P.windows(rows)


def test_future_xy_cut_short_at_track_end():
    rows = make_rows([(0, 3, 1, 60, None), (0, 4, 1, 60, None)])
    last = np.flatnonzero(rows['vehicle'] == 3)[-1]
    i = last - 10  # 10 future frames left: points t+2..t+10 valid
    xy, valid = P.future_xy(rows, [i])
    assert valid[0].tolist() == [True] * 5 + [False] * 20
    assert np.isnan(xy[0, 5:]).all()
    assert np.allclose(xy[0, :5, 0], rows['x'][i] + 0.2 * np.arange(1, 6) * 10.0)
    # never leaks into the next vehicle's track
    assert np.allclose(xy[0, :5, 1], rows['y'][i])


def test_future_xy_with_gap_in_frames():
    rows = make_rows([(0, 3, 1, 60, None)])
    rows = np.delete(rows, 44)  # frame 45 missing
    i = int(np.flatnonzero(rows['frame'] == 41)[0])
    _, valid = P.future_xy(rows, [i])
    assert not valid[0, 1]  # t+4 = frame 45
    assert valid[0, 0] and valid[0, 2]


def test_behaviour_labels_pm40_clipped():
    lanes = np.r_[np.full(50, 2), np.full(50, 3)]
    rows = make_rows([(0, 1, 1, 100, lanes), (0, 2, 1, 100, None)])
    lab = P.behaviour_labels(rows, 'i80')
    v1 = lab[:100]
    # rows 0..9 look 40 ahead at rows <=49 (lane 2), row 10 looks at row 50 (lane 3)
    assert not v1[:10].any() and v1[10:90].all() and not v1[90:].any()
    assert not lab[100:].any()


def test_behaviour_labels_us101_merges_aux_and_ramps():
    lanes = np.r_[np.full(50, 7), np.full(50, 6)]
    rows = make_rows([(0, 1, 1, 100, lanes)])
    assert not P.behaviour_labels(rows, 'us101').any()
    assert P.behaviour_labels(rows, 'i80')[45]
    with pytest.raises(P.ProtocolError, match='site'):
        P.behaviour_labels(rows, 'mars')


def test_horizon_metrics_counts_only_reached_horizons():
    true = np.zeros((3, 25, 2))
    pred = np.zeros((3, 25, 2))
    pred[:, :, 0] = np.array([3.0, 4.0, 0.0])[:, None]
    valid = np.ones((3, 25), bool)
    valid[2, 10:] = False  # sample 3 reaches only 1 and 2 s
    m = P.horizon_metrics(pred, true, valid)
    assert m['counts'].tolist() == [3, 3, 2, 2, 2]
    assert np.isclose(m['rmse'][0], np.sqrt(25 / 3))
    assert np.isclose(m['rmse'][4], np.sqrt(25 / 2))
    assert np.isclose(m['fde'][0], 7 / 3) and np.isclose(m['fde'][4], 3.5)


def test_multimodal_metrics_min_over_goals_and_nll():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(4, 25, 2))
    valid = np.ones((4, 25), bool)
    pred = np.stack([true + 5.0, true + 0.1, true - 9.0], axis=1)
    prob = np.array([[0.2, 0.5, 0.3]] * 4)
    goal_valid = np.ones((4, 3), bool)
    goal_valid[0, 1] = False  # sample 0 lacks the close goal
    cov = np.broadcast_to(np.eye(2), (4, 3, 25, 2, 2)).copy()
    m = P.multimodal_metrics(pred, prob, cov, goal_valid, true, valid, cov_floor=0.0)
    d_close, d_far = np.hypot(0.1, 0.1), np.hypot(5.0, 5.0)
    assert np.allclose(m['min_fde'], (3 * d_close + d_far) / 4)
    assert np.allclose(m['min_ade'], (3 * d_close + d_far) / 4)
    # NLL of sample 1: mixture of three unit Gaussians
    def logn(dist2):
        return -0.5 * dist2 - np.log(2 * np.pi)
    lik = 0.2 * np.exp(logn(50.0)) + 0.5 * np.exp(logn(0.02)) + 0.3 * np.exp(logn(162.0))
    lik0 = (0.2 * np.exp(logn(50.0)) + 0.3 * np.exp(logn(162.0))) / 0.5
    expected = (3 * -np.log(lik) - np.log(lik0)) / 4
    assert np.allclose(m['nll'], expected)


def test_multimodal_nll_finite_for_zero_covariance_with_floor():
    true = np.zeros((1, 25, 2))
    pred = np.zeros((1, 1, 25, 2))
    m = P.multimodal_metrics(pred, np.ones((1, 1)), np.zeros((1, 1, 25, 2, 2)), np.ones((1, 1), bool),
                             true, np.ones((1, 25), bool))
    assert np.allclose(m['nll'], np.log(2 * np.pi * P.COV_FLOOR))


def test_aggregate_merges_strata_exactly_and_ml_goal_breaks_ties_by_column():
    rng = np.random.default_rng(1)
    err = rng.uniform(0, 3, size=(10, 5))
    err[3, 2:] = np.nan
    whole, counts = P.aggregate(err, 'rmse')
    a, ca = P.aggregate(err[:4], 'rmse')
    b, cb = P.aggregate(err[4:], 'rmse')
    merged = np.sqrt((a ** 2 * ca + b ** 2 * cb) / (ca + cb))
    assert np.allclose(whole, merged) and counts.tolist() == [10, 10, 9, 9, 9]
    with pytest.raises(P.ProtocolError, match='how'):
        P.aggregate(err, 'median')
    pred = np.zeros((1, 3, 25, 2))
    e = P.multimodal_errors(pred, np.array([[0.4, 0.4, 0.2]]), np.zeros((1, 3, 25, 2, 2)),
                            np.array([[True, True, True]]), np.zeros((1, 25, 2)), np.ones((1, 25), bool))
    assert e['ml_goal'].tolist() == [0]
