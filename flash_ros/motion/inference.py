"""Recursive Bayesian goal inference (paper, "Bayesian Inference"), vectorised over all agents.

The posterior of every (agent, goal) pair lives in one flat array ordered by the pair
key `(agent id << 32) | goal id`, so every agent's goals form one contiguous segment
and per-agent sums and maxima are `np.*.reduceat` calls, not Python loops.

One step, at time t, for an agent seen before:
1. `carry_over` maps the posterior of t-1 onto the goals of t by goal id: the mass
   of a goal that disappeared is shared equally by the surviving ones; each new goal
   gets exactly 1/count (count = the agent's goals at t), which the others give up in
   proportion to their mass. An agent with no surviving goal restarts uniform.
2. `log_likelihood`: the trajectory predicted for each goal at t-1, interpolated at
   the elapsed time, against the observation at t:
   N(x | x_hat, sx^2) N(y | y_hat, sy^2) N(phi | phi_hat, sphi^2) with phi the
   velocity direction.
3. `log_bias`: the lateral-acceleration bias exp(-lam * max(max_alpha_g - max_alpha, 0))
   of the trajectory predicted for each goal at t (paper, Figure 5: the bias weighs the
   goals by the plan made now, so it also applies at an agent's first observation, where
   the prior is uniform and the bias alone orders the goals).
4. `update`: Bayes' rule in log space (per-agent log-sum-exp), then forgetting, a mix
   with the uniform: p = (1 - gamma) p + gamma / count, so no goal falls below
   gamma / count (gamma > 0 is enforced by the config: a goal at probability 0 could
   never come back). New goals have no t-1 trajectory: they get the agent's evidence
   (the prior-weighted likelihood of the surviving goals) as likelihood, which leaves
   their 1/count unchanged by the Bayes step.

Guards: a pair whose likelihood or bias is not finite (a NaN trajectory, a NaN
observation) counts as a pair without evidence this step (`update`), so a NaN never
reaches the posterior of the agent's other goals nor the next step; the predictor
counts such pairs (`Predictor.last_dropped`).
"""

from __future__ import annotations

import numpy as np

from flash_ros.config import InferenceConfig


class InferenceError(ValueError):
    """Inputs of the goal inference are inconsistent (shapes, ordering)."""


def pair_keys(agent_id: np.ndarray, goal_id: np.ndarray) -> np.ndarray:
    """uint64 key (agent id << 32) | goal id: sorting by it orders pairs by (agent, goal)."""
    return (np.asarray(agent_id, dtype=np.uint64) << np.uint64(32)) | np.asarray(goal_id, dtype=np.uint64)


def key_agent(keys: np.ndarray) -> np.ndarray:
    return (np.asarray(keys, dtype=np.uint64) >> np.uint64(32)).astype(np.uint32)


def segments(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of each agent's run in sorted pair keys."""
    agent = key_agent(keys)
    n = agent.size
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if n > 1 and (keys[1:] <= keys[:-1]).any():
        raise InferenceError('inference: pair keys must be strictly increasing (sorted by agent, goal)')
    first = np.empty(n, bool)
    first[0] = True
    np.not_equal(agent[1:], agent[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    counts = np.empty(starts.size, np.int64)
    np.subtract(starts[1:], starts[:-1], out=counts[:-1])
    counts[-1] = n - starts[-1]
    return starts, counts


def _log0(x: np.ndarray) -> np.ndarray:
    """np.log with log(0) = -inf and no divide-by-zero warning (cheaper than an errstate context)."""
    out = np.full(x.shape, -np.inf)
    return np.log(x, out=out, where=x != 0)


def _segment_logsumexp(logp: np.ndarray, starts: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """log sum exp of each segment, (n_segments,); -inf for an all -inf segment. `seg`: the segment of every
    element (np.repeat(np.arange(n_segments), counts))."""
    peak = np.maximum.reduceat(logp, starts)
    safe = np.where(np.isfinite(peak), peak, 0.0)
    total = np.add.reduceat(np.exp(logp - safe[seg]), starts)
    return safe + _log0(total)


def carry_over(prev_keys: np.ndarray, prev_prob: np.ndarray, keys: np.ndarray,
               starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prior over the goals of t from the posterior of t-1, matched by pair key.

    Returns (prior (m,), index into prev of each matched pair or -1). Agents absent
    from `prev_keys` start uniform (the paper's prior at the first observation).
    """
    m = keys.size
    if m == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    if prev_keys.size:
        pos = np.minimum(np.searchsorted(prev_keys, keys), prev_keys.size - 1)
        matched = prev_keys[pos] == keys
    else:
        pos = np.zeros(m, dtype=np.int64)
        matched = np.zeros(m, dtype=bool)
    p = np.where(matched, prev_prob[pos] if prev_keys.size else 0.0, 0.0)
    survived_mass = np.add.reduceat(p, starts)
    n_matched = np.add.reduceat(matched.astype(np.int64), starts)
    # vanished mass = 1 - survived: shared equally by the survivors; new goals take n_new/count
    share = np.where(n_matched > 0, (1.0 - survived_mass) / np.maximum(n_matched, 1), 0.0)
    scale = n_matched / counts
    rep = np.repeat
    uniform = rep(1.0 / counts, counts)
    prior = np.where(matched, (p + rep(share, counts)) * rep(scale, counts), uniform)
    return prior, np.where(matched, pos, -1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angle difference wrapped to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def log_likelihood(x_hat: np.ndarray, y_hat: np.ndarray, phi_hat: np.ndarray,
                   x: np.ndarray, y: np.ndarray, phi: np.ndarray, cfg: InferenceConfig) -> np.ndarray:
    """Log-likelihood (up to a constant) of the observation (x, y, phi) for each predicted pair, (m,)."""
    ex = (x - x_hat) / cfg.sigma_x
    ey = (y - y_hat) / cfg.sigma_y
    ephi = wrap_angle(phi - phi_hat) / cfg.sigma_phi
    return -0.5 * (ex * ex + ey * ey + ephi * ephi)


def log_bias(max_lat: np.ndarray, cfg: InferenceConfig) -> np.ndarray:
    """log of the lateral-acceleration bias exp(-lam * max(max_alpha_g - max_alpha, 0)) of each pair, (m,)."""
    return -cfg.lam * np.maximum(np.asarray(max_lat, dtype=np.float64) - cfg.max_alpha, 0.0)


def update(prior: np.ndarray, loglik: np.ndarray, has_lik: np.ndarray, starts: np.ndarray, counts: np.ndarray,
           cfg: InferenceConfig, bias: np.ndarray | None = None, biased: np.ndarray | None = None) -> np.ndarray:
    """Posterior (m,) from the prior, the log-likelihoods and which pairs have one, with forgetting.

    Pairs with `has_lik` False (new goals, no trajectory at t-1) take the agent's
    evidence as likelihood. `bias` (m,) is the log lateral-acceleration bias of the
    trajectories predicted now, applied to the pairs where `biased` (m,) is True (the
    caller marks whole agents: those seen for the first time and those scored this
    step). An agent with neither a likelihood nor a bias keeps its prior. Non-finite
    likelihoods count as none and non-finite biases as 0 (see the module's guards).
    """
    m = prior.size
    if m == 0:
        return np.zeros(0)
    if not (loglik.size == has_lik.size == m and counts.sum() == m):
        raise InferenceError(f'inference: {m} priors, {loglik.size} likelihoods, {counts.sum()} pairs in segments')
    has_lik = has_lik & np.isfinite(loglik)
    seg = np.repeat(np.arange(starts.size), counts)  # x[seg] is np.repeat(x, counts), a cheaper gather
    if bias is None or biased is None:
        log_b = np.zeros(m)
        any_bias = np.zeros(starts.size, bool)
    else:
        if bias.size != m or biased.size != m:
            raise InferenceError(f'inference: {m} priors, {bias.size} biases, {biased.size} bias flags')
        log_b = np.where(biased & np.isfinite(bias), bias, 0.0)
        any_bias = np.logical_or.reduceat(biased, starts)
    log_prior = _log0(prior)
    lik = np.where(has_lik, loglik, -np.inf)
    # evidence of the pairs that have a likelihood, normalised by their prior mass
    log_ev = _segment_logsumexp(log_prior + lik, starts, seg)
    log_mass = _segment_logsumexp(np.where(has_lik, log_prior, -np.inf), starts, seg)
    any_lik = np.isfinite(log_mass)
    neutral = np.where(any_lik, log_ev - np.where(any_lik, log_mass, 0.0), 0.0)
    lik = np.where(has_lik, loglik, neutral[seg])
    log_post = log_prior + lik + log_b
    log_post -= _segment_logsumexp(log_post, starts, seg)[seg]
    post = np.exp(log_post)
    post /= np.add.reduceat(post, starts)[seg]  # exact renormalisation after exp rounding
    # forgetting only where there was evidence: an agent with no likelihood nor bias this step keeps its prior
    gamma = np.where(any_lik | any_bias, cfg.gamma, 0.0)[seg]
    return (1.0 - gamma) * post + gamma * (1.0 / counts)[seg]
