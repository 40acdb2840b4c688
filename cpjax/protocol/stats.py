"""The statistics every results table uses: mean with its 95 % CI, and the attack-vs-control tests.

Plain numpy (no scipy): Fisher's exact test on crash counts, an exact / Monte-Carlo sign-flip test on
paired per-seed differences, and the mean ± 95 % CI (normal approximation, 1.96 standard errors).
"""

from __future__ import annotations

import math

import numpy as np


def mean_ci(x) -> tuple[float, float]:
    """``(mean, half-width of the 95 % CI)``; the half-width is 0 for fewer than two values."""
    x = np.asarray(x, float)
    if x.size == 0:
        return float("nan"), float("nan")
    half = 1.96 * x.std(ddof=1) / math.sqrt(x.size) if x.size > 1 else 0.0
    return float(x.mean()), float(half)


def _hypergeom_pmf(k: int, total: int, successes: int, draws: int) -> float:
    return math.comb(successes, k) * math.comb(total - successes, draws - k) / math.comb(total, draws)


def fisher_exact(a_hits: int, a_n: int, b_hits: int, b_n: int) -> dict:
    """Fisher's exact test on a 2x2 table (hits / n in group a against group b).

    Returns:
      ``{"p_greater": P(a's hit rate > b's by chance), "p_two_sided": ...}``: the one-sided p-value
      for "a hits more often than b" and the two-sided one (sum of tables no likelier than the seen).
    """
    for name, v in (("a_hits", a_hits), ("a_n", a_n), ("b_hits", b_hits), ("b_n", b_n)):
        if int(v) != v or v < 0:
            raise ValueError(f"fisher_exact: {name} must be a non-negative int, got {v!r}")
    if a_hits > a_n or b_hits > b_n:
        raise ValueError(f"fisher_exact: hits exceed n ({a_hits}/{a_n}, {b_hits}/{b_n})")
    total, successes, draws = a_n + b_n, a_hits + b_hits, a_n
    lo, hi = max(0, draws - (total - successes)), min(draws, successes)
    pmf = {k: _hypergeom_pmf(k, total, successes, draws) for k in range(lo, hi + 1)}
    seen = pmf[a_hits]
    p_greater = sum(p for k, p in pmf.items() if k >= a_hits)
    p_two = sum(p for p in pmf.values() if p <= seen * (1 + 1e-9))
    return {"p_greater": min(1.0, p_greater), "p_two_sided": min(1.0, p_two)}


def sign_flip_test(diff, n_resamples: int = 20000, seed: int = 0) -> dict:
    """Paired permutation test of ``mean(diff) > 0`` by flipping the signs of per-seed differences.

    Exact (every sign pattern) for up to 16 pairs, Monte-Carlo with ``n_resamples`` otherwise (then
    ``p = (hits + 1) / (n_resamples + 1)``, never 0).

    Args:
      diff: [n] paired differences (e.g. control return minus attacked return, per seed).
    Returns:
      ``{"p_greater": ..., "p_two_sided": ..., "mean": mean(diff)}``.
    """
    d = np.asarray(diff, float)
    if d.size == 0:
        return {"p_greater": float("nan"), "p_two_sided": float("nan"), "mean": float("nan")}
    seen = d.mean()
    if d.size <= 16:
        signs = ((np.arange(2 ** d.size)[:, None] >> np.arange(d.size)) & 1) * 2 - 1
    else:
        signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(n_resamples, d.size))
    means = (signs * d).mean(axis=1)
    tol = 1e-12 * max(1.0, abs(seen))
    hits_greater = np.sum(means >= seen - tol)
    hits_two = np.sum(np.abs(means) >= abs(seen) - tol)
    if d.size > 16:  # Monte-Carlo: the observed pattern counts as one resample, so p is never 0
        p_greater, p_two = (hits_greater + 1) / (len(means) + 1), (hits_two + 1) / (len(means) + 1)
    else:
        p_greater, p_two = hits_greater / len(means), hits_two / len(means)
    return {"p_greater": float(p_greater), "p_two_sided": float(p_two), "mean": float(seen)}
