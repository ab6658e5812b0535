"""MarkerArray of predictions: valid CDR (rosbags reads and re-serializes it identically), the right picture."""

import numpy as np
import pytest

from flash_ros.frame import GoalType, Predictions, empty_predictions
from flash_ros.ros import markers


def _table(n_agents: int = 4, n_goals: int = 3, steps: int = 50, seed: int = 1) -> np.ndarray:
    """Agents x goals x steps rows in (id, goal, t) order with distinct probabilities and covariances."""
    rng = np.random.default_rng(seed)
    tab = empty_predictions(n_agents * n_goals * steps)
    agent = np.repeat(np.arange(n_agents), n_goals * steps)
    goal = np.tile(np.repeat(np.arange(n_goals), steps), n_agents)
    tab['id'] = 1000 + 7 * agent
    tab['goal'] = 10 * goal + 3
    tab['goal_type'] = goal % len(GoalType)
    prob = rng.dirichlet(np.ones(n_goals), n_agents)
    tab['probability'] = prob[agent, goal]
    tab['t'] = np.tile(np.arange(1, steps + 1) * 0.1, n_agents * n_goals)
    tab['x'] = rng.uniform(0, 500, n_agents)[agent] + 25.0 * tab['t']
    tab['y'] = -3.7 * agent + 0.6 * goal * tab['t']
    tab['cov_xx'] = 0.2 + tab['t'] ** 2
    tab['cov_yy'] = 0.1 + 0.3 * tab['t']
    tab['cov_xy'] = 0.05 * tab['t'] * (1 + goal)
    return tab


def _decode(pred, stamp=(1113433135, 300000000)):
    raw = markers.encode_markers(pred, stamp)
    msg = markers.decode_markers(raw)
    return raw, msg


def test_markers_cdr_is_canonical():
    pred = Predictions(stamp=12.5, table=_table(), frame_id='map')
    raw, msg = _decode(pred)
    assert markers.reserialize(msg) == raw


def test_markers_picture():
    tab = _table()
    pred = Predictions(stamp=0.0, table=tab, frame_id='world')
    _, msg = _decode(pred, stamp=(1113433135, 300000000))
    ms = msg.markers
    assert ms[0].action == markers.DELETEALL
    assert all(m.header.frame_id == 'world' for m in ms)
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) == (1113433135, 300000000) for m in ms)
    assert len({m.id for m in ms}) == len(ms)

    strips = [m for m in ms if m.ns == markers.NS_TRAJECTORY]
    pairs = sorted(set(zip(tab['id'].tolist(), tab['goal'].tolist(), strict=True)))
    assert len(strips) == len(pairs)
    for m, (i, g) in zip(strips, pairs, strict=True):
        rows = tab[(tab['id'] == i) & (tab['goal'] == g)]
        k = np.round(rows['t'] / markers.STRIP_STEP)
        keep = np.isclose(k * markers.STRIP_STEP, rows['t'], atol=1e-4)
        keep[-1] = True
        want = np.stack([rows['x'][keep], rows['y'][keep]], 1)
        got = np.array([[p.x, p.y] for p in m.points])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        assert m.type == markers.LINE_STRIP
        assert m.color.a == pytest.approx(float(rows['probability'][0]), abs=1e-6)
        want_rgb = markers.GOAL_COLOURS[GoalType(int(rows['goal_type'][0]))]
        assert (m.color.r, m.color.g, m.color.b) == pytest.approx(want_rgb, abs=1e-6)

    ellipses = [m for m in ms if m.ns == markers.NS_COVARIANCE]
    n_agents = np.unique(tab['id']).size
    assert len(ellipses) == n_agents * len(markers.ELLIPSE_TIMES)
    best = pred.most_likely()
    centres = best[np.isin(np.round(best['t'], 3), markers.ELLIPSE_TIMES)]
    assert len(centres) == len(ellipses)
    for m, row in zip(ellipses, centres, strict=True):
        pts = np.array([[p.x, p.y] for p in m.points]) - [row['x'], row['y']]
        cov = np.array([[row['cov_xx'], row['cov_xy']], [row['cov_xy'], row['cov_yy']]], dtype=np.float64)
        q = np.einsum('si,ij,sj->s', pts, np.linalg.inv(cov), pts)
        np.testing.assert_allclose(q, markers.ELLIPSE_SCALE ** 2, rtol=1e-5)
        np.testing.assert_allclose(pts[0], pts[-1], atol=1e-9)  # closed outline
        assert m.color.a == pytest.approx(float(row['probability']), abs=1e-6)

    labels = [m for m in ms if m.ns == markers.NS_LABEL]
    assert [m.text for m in labels] == [str(i) for i in np.unique(tab['id'])]
    assert all(m.type == markers.TEXT_VIEW_FACING for m in labels)
    assert len(ms) == 1 + len(strips) + len(ellipses) + len(labels)


def test_markers_order_independent_and_empty():
    tab = _table(n_agents=3, seed=4)
    shuffled = tab[np.random.default_rng(0).permutation(tab.size)]
    a = markers.encode_markers(Predictions(stamp=3.0, table=tab))
    b = markers.encode_markers(Predictions(stamp=3.0, table=shuffled))
    assert a == b
    raw, msg = _decode(Predictions(stamp=3.0, table=empty_predictions()))
    assert [m.action for m in msg.markers] == [markers.DELETEALL]
    assert markers.reserialize(msg) == raw


def test_markers_degenerate_covariance_draws_finite_points():
    tab = _table(n_agents=2, seed=2)
    tab['cov_xx'][:] = 0.0
    tab['cov_xy'][:] = np.nan
    tab['cov_yy'][:] = -1.0
    _, msg = _decode(Predictions(stamp=1.0, table=tab))
    pts = np.array([[p.x, p.y] for m in msg.markers if m.ns == markers.NS_COVARIANCE for p in m.points])
    assert pts.size and np.isfinite(pts).all()


def test_stamp_parts():
    assert markers.stamp_parts(12.25) == (12, 250_000_000)
    assert markers.stamp_parts(-0.5) == (-1, 500_000_000)
    sec, ns = markers.stamp_parts(1113433135.9999999999)
    assert 0 <= ns < 1_000_000_000 and sec * 10**9 + ns == pytest.approx(1113433136 * 10**9, abs=200)
