"""Goal inference: property tests of carry-over, update and forgetting."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flash_ros.config import InferenceConfig
from flash_ros.motion.inference import (
    InferenceError,
    carry_over,
    log_bias,
    log_likelihood,
    pair_keys,
    segments,
    update,
)

CFG = InferenceConfig()


def keys_of(goals_per_agent):
    """{agent id: [goal ids]} -> sorted pair keys."""
    ids, goals = [], []
    for a, gs in goals_per_agent.items():
        ids += [a] * len(gs)
        goals += list(gs)
    k = pair_keys(np.array(ids, np.uint32), np.array(goals, np.uint32))
    return np.sort(k)


def normalised(rng, counts):
    p = rng.uniform(0.05, 1.0, counts.sum())
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    return p / np.repeat(np.add.reduceat(p, starts), counts)


goal_sets = st.dictionaries(st.integers(1, 50), st.sets(st.integers(0, 600), min_size=1, max_size=6),
                            min_size=1, max_size=8)


@settings(max_examples=100, deadline=None)
@given(before=goal_sets, after=goal_sets, seed=st.integers(0, 2 ** 31))
def test_carry_over_new_goal_gets_one_over_count_and_removed_mass_is_shared(before, after, seed):
    rng = np.random.default_rng(seed)
    prev_keys = keys_of(before)
    _, prev_counts = segments(prev_keys)
    prev_prob = normalised(rng, prev_counts)
    keys = keys_of(after)
    starts, counts = segments(keys)
    prior, idx = carry_over(prev_keys, prev_prob, keys, starts, counts)
    np.testing.assert_allclose(np.add.reduceat(prior, starts), 1.0, atol=1e-12)
    prev = dict(zip(prev_keys.tolist(), prev_prob.tolist(), strict=True))
    for a, s, c in zip(sorted(after), starts, counts, strict=True):
        seg = keys[s:s + c].tolist()
        p = prior[s:s + c]
        old = [k for k in prev if k >> 32 == a]
        survivors = [i for i, k in enumerate(seg) if k in prev]
        if not survivors:  # new agent or no goal survived: uniform
            np.testing.assert_allclose(p, 1.0 / c)
            continue
        new = [i for i in range(c) if i not in survivors]
        np.testing.assert_allclose(p[new], 1.0 / c)  # exactly 1/count
        removed = 1.0 - sum(prev[seg[i]] for i in survivors)
        expect = np.array([prev[seg[i]] + removed / len(survivors) for i in survivors]) * len(survivors) / c
        np.testing.assert_allclose(p[survivors], expect, atol=1e-12)
        assert sum(prev[k] for k in old) == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(counts=st.lists(st.integers(1, 7), min_size=1, max_size=10), seed=st.integers(0, 2 ** 31),
       scale=st.floats(0.0, 1e4))
def test_posterior_sums_to_one_and_never_below_gamma_over_n(counts, seed, scale):
    rng = np.random.default_rng(seed)
    counts = np.array(counts)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    prior = normalised(rng, counts)
    loglik = -scale * rng.random(counts.sum())  # up to 1e4 nats apart: exp underflows without log space
    has = rng.random(counts.sum()) < 0.8
    post = update(prior, loglik, has, starts, counts, CFG)
    np.testing.assert_allclose(np.add.reduceat(post, starts), 1.0, atol=1e-12)
    any_lik = np.repeat(np.add.reduceat(has.astype(int), starts) > 0, counts)
    floor = CFG.gamma / np.repeat(counts, counts)
    assert (post[any_lik] >= floor[any_lik] - 1e-15).all()
    # an agent without any likelihood keeps its prior
    np.testing.assert_allclose(post[~any_lik], prior[~any_lik])


def test_new_goal_keeps_one_over_count_through_the_update():
    counts = np.array([3])
    starts = np.array([0])
    prior = np.array([0.5, 1.0 / 6, 1.0 / 3])  # third goal new: 1/3 from carry-over
    loglik = np.array([-0.1, -5.0, 0.0])
    has = np.array([True, True, False])
    post = update(prior, loglik, has, starts, counts, CFG)
    assert post[2] == pytest.approx(1.0 / 3, abs=1e-12)
    assert post[0] > post[1]


def test_likelihood_prefers_the_matching_prediction_and_the_bias_penalises_lateral_acceleration():
    obs = (np.array([10.0, 10.0]), np.array([0.0, 0.0]), np.array([0.0, 0.0]))
    ll = log_likelihood(np.array([10.0, 10.0]), np.array([0.0, 1.0]), np.array([0.0, 0.2]), *obs, CFG)
    assert ll[0] > ll[1]
    # the trajectory with more lateral acceleration is less likely, by lam per m/s^2
    b = log_bias(np.array([1.0, 3.0]), CFG)
    assert b[0] - b[1] == pytest.approx(CFG.lam * 2.0)
    # angles wrap: pi - eps against -pi + eps is a small difference
    ll = log_likelihood(np.zeros(1), np.zeros(1), np.array([np.pi - 0.01]), np.zeros(1), np.zeros(1),
                        np.array([-np.pi + 0.01]), CFG)
    assert ll[0] == pytest.approx(-0.5 * (0.02 / CFG.sigma_phi) ** 2)


def test_bias_orders_the_goals_of_a_first_observation():
    """First observation (paper, Figure 5): uniform prior, no likelihood, the bias of the plans made now decides."""
    counts, starts = np.array([3]), np.array([0])
    prior = np.full(3, 1 / 3)
    post = update(prior, np.zeros(3), np.zeros(3, bool), starts, counts, CFG,
                  bias=log_bias(np.array([4.0, 0.2, 2.0]), CFG), biased=np.ones(3, bool))
    assert np.argmax(post) == 1
    assert post[1] > post[2] > post[0]
    # not biased (a repeated stamp): the prior stays
    np.testing.assert_array_equal(update(prior, np.zeros(3), np.zeros(3, bool), starts, counts, CFG,
                                         bias=log_bias(np.array([4.0, 0.2, 2.0]), CFG), biased=np.zeros(3, bool)),
                                  prior)


def test_non_finite_likelihoods_and_biases_do_not_spread():
    counts, starts = np.array([3, 2]), np.array([0, 3])
    prior = np.array([0.2, 0.3, 0.5, 0.4, 0.6])
    loglik = np.array([np.nan, -1.0, -2.0, np.inf, -np.inf])
    bias = np.array([0.0, np.nan, -0.5, 0.0, 0.0])
    post = update(prior, loglik, np.ones(5, bool), starts, counts, CFG, bias=bias, biased=np.ones(5, bool))
    assert np.isfinite(post).all()
    np.testing.assert_allclose(np.add.reduceat(post, starts), 1.0, atol=1e-12)
    # the NaN pair counts as one without evidence: it takes the agent's evidence, so it keeps its prior share of
    # the Bayes step; the others are compared with each other as without the NaN
    ref = update(prior[1:3] / prior[1:3].sum(), loglik[1:3], np.ones(2, bool), np.array([0]), np.array([2]), CFG,
                 bias=np.array([0.0, -0.5]), biased=np.ones(2, bool))
    g = CFG.gamma
    bayes, bayes_ref = (post[:3] - g / 3) / (1 - g), (ref - g / 2) / (1 - g)  # before the mix with the uniform
    assert bayes[2] / bayes[1] == pytest.approx(bayes_ref[1] / bayes_ref[0], rel=1e-9)
    # an agent whose every likelihood is non-finite keeps its prior (no evidence at all)
    np.testing.assert_allclose(post[3:], (1 - CFG.gamma) * prior[3:] + CFG.gamma / 2)


def test_gamma_is_bounded_away_from_zero_and_a_vanished_goal_recovers():
    from flash_ros.config import ConfigError, from_flat
    with pytest.raises(ConfigError, match='inference.gamma=0.0 is outside'):
        from_flat({'inference.gamma': 0.0})
    lo = InferenceConfig(gamma=from_flat({'inference.gamma': 0.001}).inference.gamma)
    counts, starts = np.array([2]), np.array([0])
    p = np.array([0.5, 0.5])
    for _ in range(200):  # goal 1 is ruled out by 1e4 nats a step: exp underflows to exactly 0 without the floor
        p = update(p, np.array([0.0, -1e4]), np.ones(2, bool), starts, counts, lo)
    assert p[1] >= lo.gamma / 2 - 1e-18
    steps = 0
    while p[1] <= 0.9 and steps < 200:  # then the evidence turns: goal 1 comes back
        p = update(p, np.array([-5.0, 0.0]), np.ones(2, bool), starts, counts, lo)
        steps += 1
    assert p[1] > 0.9 and steps < 10


def test_repeated_evidence_concentrates_the_posterior():
    counts, starts = np.array([3]), np.array([0])
    p = np.full(3, 1 / 3)
    for _ in range(30):
        p = update(p, np.array([0.0, -2.0, -3.0]), np.ones(3, bool), starts, counts, CFG)
    assert p[0] > 0.9
    assert p.min() >= CFG.gamma / 3 - 1e-15


def test_unsorted_keys_are_rejected():
    with pytest.raises(InferenceError, match='strictly increasing'):
        segments(np.array([5, 3], np.uint64))
