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
from flash_ros.jit import maximum, njit, pairwise_sum


class InferenceError(ValueError):
    """Inputs of the goal inference are inconsistent (shapes, ordering)."""


def pair_keys(agent_id: np.ndarray, goal_id: np.ndarray) -> np.ndarray:
    """uint64 key (agent id << 32) | goal id: sorting by it orders pairs by (agent, goal)."""
    return (np.asarray(agent_id, dtype=np.uint64) << np.uint64(32)) | np.asarray(goal_id, dtype=np.uint64)


def key_agent(keys: np.ndarray) -> np.ndarray:
    return (np.asarray(keys, dtype=np.uint64) >> np.uint64(32)).astype(np.uint32)


def segments(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of each agent's run in sorted pair keys (compiled, one pass)."""
    keys = np.ascontiguousarray(keys, np.uint64)
    starts = np.empty(keys.size, np.int64)
    n_seg = _segments_kernel(keys, starts)
    if n_seg < 0:
        raise InferenceError('inference: pair keys must be strictly increasing (sorted by agent, goal)')
    starts = starts[:n_seg]
    counts = np.empty(n_seg, np.int64)
    if n_seg:
        np.subtract(starts[1:], starts[:-1], out=counts[:-1])
        counts[-1] = keys.size - starts[-1]
    return starts, counts


@njit
def _segments_kernel(keys, starts):
    """starts[:s] = the first pair of each agent's run; returns s, or -1 if the keys are not strictly increasing."""
    s = 0
    for i in range(keys.size):
        if i and keys[i] <= keys[i - 1]:
            return -1
        if i == 0 or (keys[i] >> np.uint64(32)) != (keys[i - 1] >> np.uint64(32)):
            starts[s] = i
            s += 1
    return s


def carry_over(prev_keys: np.ndarray, prev_prob: np.ndarray, keys: np.ndarray,
               starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Prior over the goals of t from the posterior of t-1, matched by pair key.

    Returns (prior (m,), index into prev of each matched pair or -1). Agents absent
    from `prev_keys` start uniform (the paper's prior at the first observation). Compiled, one agent
    segment at a time.
    """
    m = keys.size
    if m == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    prior, idx = np.empty(m), np.empty(m, np.int64)
    _carry_kernel(np.ascontiguousarray(prev_keys, np.uint64), np.ascontiguousarray(prev_prob, np.float64),
                  np.ascontiguousarray(keys, np.uint64), np.ascontiguousarray(starts, np.int64),
                  np.ascontiguousarray(counts, np.int64), prior, idx)
    return prior, idx


@njit
def _carry_kernel(prev_keys, prev_prob, keys, starts, counts, prior, idx):
    """`carry_over`: the vanished mass (1 - survived) shared equally by the survivors; new goals take n_new/count."""
    n_prev = prev_keys.size
    p = np.empty(keys.size)
    for i in range(keys.size):
        j = min(np.searchsorted(prev_keys, keys[i]), n_prev - 1) if n_prev else -1
        hit = j >= 0 and prev_keys[j] == keys[i]
        idx[i] = j if hit else -1
        p[i] = prev_prob[j] if hit else 0.0
    for s in range(starts.size):
        a, c = starts[s], counts[s]
        b = a + c
        survived = p[a] + pairwise_sum(p[a + 1:b])  # np.add.reduceat's order
        n_matched = 0
        for i in range(a, b):
            if idx[i] >= 0:
                n_matched += 1
        share = (1.0 - survived) / max(n_matched, 1) if n_matched > 0 else 0.0
        scale = n_matched / c
        uniform = 1.0 / c
        for i in range(a, b):
            prior[i] = (p[i] + share) * scale if idx[i] >= 0 else uniform


@njit(inline='always')
def _loglik(x_hat, y_hat, phi_hat, x, y, phi, sx, sy, sphi):
    """Log-likelihood (up to a constant) of one observation; the angle difference wrapped to [-pi, pi)."""
    ex = (x - x_hat) / sx
    ey = (y - y_hat) / sy
    ephi = (((phi - phi_hat) + np.pi) % (2.0 * np.pi) - np.pi) / sphi
    return -0.5 * (ex * ex + ey * ey + ephi * ephi)


def log_likelihood(x_hat: np.ndarray, y_hat: np.ndarray, phi_hat: np.ndarray,
                   x: np.ndarray, y: np.ndarray, phi: np.ndarray, cfg: InferenceConfig) -> np.ndarray:
    """Log-likelihood (up to a constant) of the observation (x, y, phi) for each predicted pair, (m,)."""
    args = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (x_hat, y_hat, phi_hat, x, y, phi)))
    out = np.empty(args[0].shape)
    _loglik_kernel(*(np.ascontiguousarray(v).reshape(-1) for v in args), float(cfg.sigma_x), float(cfg.sigma_y),
                   float(cfg.sigma_phi), out.reshape(-1))
    return out


@njit
def _loglik_kernel(x_hat, y_hat, phi_hat, x, y, phi, sx, sy, sphi, out):
    for i in range(out.size):
        out[i] = _loglik(x_hat[i], y_hat[i], phi_hat[i], x[i], y[i], phi[i], sx, sy, sphi)


def score_pairs(prev_idx: np.ndarray, prev_stamp: np.ndarray, prev_x: np.ndarray, prev_y: np.ndarray,
                prev_yaw: np.ndarray, prev_tan_slip: np.ndarray, stamp: float, dt: float, agent: np.ndarray,
                x: np.ndarray, y: np.ndarray, phi: np.ndarray, starts: np.ndarray, counts: np.ndarray,
                cfg: InferenceConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The evidence of this step's m pairs from the trajectories stored at t-1 (compiled).

    `prev_idx` (m,): the stored pair of each pair (carry_over) or -1; `prev_*`: the stored pairs' prediction
    stamps (k,) and first trajectory columns (k, keep) at steps of `dt`; `agent` (m,): each pair's agent, an
    index into the observation (x, y, phi) of the agents (phi the course). The stored trajectory is
    interpolated at the elapsed time (the course as yaw + arctan(tan_slip) at the two columns). Returns
    (loglik (m,), has_lik (m,): a matched pair with time elapsed and a finite likelihood, biased (m,): every
    pair of an agent with evidence or with no goal from t-1, n_bad: pairs whose likelihood was not finite
    (no evidence from them this step))."""
    m = prev_idx.size
    loglik, has_lik, biased = np.zeros(m), np.empty(m, np.bool_), np.empty(m, np.bool_)
    n_bad = _score_kernel(prev_idx, prev_stamp, prev_x, prev_y, prev_yaw, prev_tan_slip, float(stamp), float(dt),
                          agent, x, y, phi, starts, counts, float(cfg.sigma_x), float(cfg.sigma_y),
                          float(cfg.sigma_phi), loglik, has_lik, biased)
    return loglik, has_lik, biased, n_bad


@njit
def _score_kernel(prev_idx, prev_stamp, px, py, pyaw, pslip, stamp, dt, agent, x, y, phi, starts, counts, sx, sy,
                  sphi, loglik, has_lik, biased):
    keep = px.shape[1]
    n_bad = 0
    for i in range(prev_idx.size):
        src = prev_idx[i]
        has_lik[i] = False
        if src < 0:
            continue
        elapsed = stamp - prev_stamp[src]
        if not elapsed > 1e-9:  # a repeated stamp carries no new evidence
            continue
        f = min(elapsed / dt, keep - 1)
        i0 = min(int(np.floor(f)), keep - 2)
        w = f - i0
        w0 = 1.0 - w
        xh = w0 * px[src, i0] + w * px[src, i0 + 1]
        yh = w0 * py[src, i0] + w * py[src, i0 + 1]
        ch = w0 * (pyaw[src, i0] + np.arctan(pslip[src, i0])) + w * (pyaw[src, i0 + 1] + np.arctan(pslip[src, i0 + 1]))
        g = agent[i]
        ll = _loglik(xh, yh, ch, x[g], y[g], phi[g], sx, sy, sphi)
        loglik[i] = ll
        if np.isfinite(ll):
            has_lik[i] = True
        else:  # guard: no evidence from this pair this step (update)
            n_bad += 1
    for s in range(starts.size):
        a, b = starts[s], starts[s] + counts[s]
        scored, any_matched = False, False
        for i in range(a, b):
            scored = scored or has_lik[i]
            any_matched = any_matched or prev_idx[i] >= 0
        for i in range(a, b):
            biased[i] = scored or not any_matched
    return n_bad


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
    use_bias = bias is not None and biased is not None
    if use_bias and (bias.size != m or biased.size != m):
        raise InferenceError(f'inference: {m} priors, {bias.size} biases, {biased.size} bias flags')
    f64 = np.float64
    post = np.empty(m)
    _update_kernel(np.ascontiguousarray(prior, f64), np.ascontiguousarray(loglik, f64),
                   np.ascontiguousarray(has_lik, np.bool_), np.ascontiguousarray(starts, np.int64),
                   np.ascontiguousarray(counts, np.int64),
                   np.ascontiguousarray(bias, f64) if use_bias else np.zeros(m),
                   np.ascontiguousarray(biased, np.bool_) if use_bias else np.zeros(m, np.bool_),
                   float(cfg.gamma), post)
    return post


@njit(inline='always')
def _segment_lse(v, e):
    """log sum exp of the segment v (-inf if all -inf), as numpy computes it per segment (maximum.reduceat's
    peak, add.reduceat's sum: v[0] first, then the pairwise sum of the rest); e: scratch of v's size."""
    peak = v[0]
    for i in range(1, v.size):
        peak = maximum(peak, v[i])
    safe = peak if np.isfinite(peak) else 0.0
    for i in range(v.size):
        e[i] = np.exp(v[i] - safe)
    total = e[0] + pairwise_sum(e[1:])
    return safe + (np.log(total) if total != 0 else -np.inf)


@njit
def _update_kernel(prior, loglik, has_lik, starts, counts, bias, biased, gamma, post):
    """`update` one agent segment at a time (same operations, same order as its numpy formulation)."""
    m = prior.size
    lp, w, e = np.empty(m), np.empty(m), np.empty(m)
    for s in range(starts.size):
        a, c = starts[s], counts[s]
        b = a + c
        any_bias = False
        for i in range(a, b):
            lp[i] = np.log(prior[i]) if prior[i] != 0 else -np.inf
            any_bias = any_bias or biased[i]
        # evidence of the pairs that have a likelihood, normalised by their prior mass
        for i in range(a, b):
            w[i] = lp[i] + (loglik[i] if has_lik[i] and np.isfinite(loglik[i]) else -np.inf)
        log_ev = _segment_lse(w[a:b], e[a:b])
        for i in range(a, b):
            w[i] = lp[i] if has_lik[i] and np.isfinite(loglik[i]) else -np.inf
        log_mass = _segment_lse(w[a:b], e[a:b])
        any_lik = np.isfinite(log_mass)
        neutral = log_ev - log_mass if any_lik else 0.0
        for i in range(a, b):
            lik = loglik[i] if has_lik[i] and np.isfinite(loglik[i]) else neutral
            w[i] = (lp[i] + lik) + (bias[i] if biased[i] and np.isfinite(bias[i]) else 0.0)
        z = _segment_lse(w[a:b], e[a:b])
        for i in range(a, b):
            post[i] = np.exp(w[i] - z)
        norm = post[a] + pairwise_sum(post[a + 1:b])  # exact renormalisation after exp rounding
        # forgetting only where there was evidence: an agent with no likelihood nor bias this step keeps its prior
        g = gamma if (any_lik or any_bias) else 0.0
        u = 1.0 / c
        for i in range(a, b):
            post[i] = (1.0 - g) * (post[i] / norm) + g * u


def warm_kernels() -> None:
    """Compile (or load from the cache) the inference kernels on one agent with two goals."""
    from flash_ros.config import InferenceConfig as _Cfg
    keys = pair_keys(np.ones(2, np.uint32), np.arange(2, dtype=np.uint32))
    starts, counts = segments(keys)
    _, idx = carry_over(keys, np.full(2, 0.5), keys, starts, counts)
    z, h = np.zeros(2), np.zeros((2, 3))
    score_pairs(idx, z, h, h, h, h, 0.1, 0.1, np.zeros(2, np.int64), z, z, z, starts, counts, _Cfg())
    log_likelihood(z, z, z, z, z, z, _Cfg())
    update(np.full(2, 0.5), np.array([-1.0, -2.0]), np.array([True, False]), starts, counts, _Cfg(),
           bias=np.zeros(2), biased=np.ones(2, bool))
