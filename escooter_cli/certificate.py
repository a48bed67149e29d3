"""How many independent runs show that a violation probability is at most epsilon?

A design violates its requirement in a run with an unknown probability p. N independent
runs with k violations give the exact one-sided Clopper-Pearson upper bound p_U(k, N) at
confidence 1 - beta: the p at which k or fewer violations have probability beta,

.. math:: P(X \\le k \\mid N, p_U) = \\beta, \\qquad X \\sim \\mathrm{Binomial}(N, p),

(p_U = 1 for k = N). The verdict "P(violation) <= epsilon with confidence 1 - beta" is
given when p_U <= epsilon: were p larger than epsilon, as few violations would appear with
probability below beta. With no violation allowed, p_U = 1 - beta^(1/N) <= epsilon needs

.. math:: N \\ge \\ln \\beta / \\ln(1 - \\varepsilon)

runs (6,905 for epsilon = beta = 1e-3). Such a test has little power: a design whose true
violation probability is epsilon / 2 passes it with probability (1 - epsilon/2)^N, about
3 %. Allowing k > 0 violations with a larger N has more power; :func:`verification_runs`
finds the least N that certifies a design at epsilon / 2 with a given probability.

The bound here is computed from its definition, by root finding on the binomial
distribution function; the test suite compares it with the beta-quantile form
p_U = B^-1(1 - beta; k + 1, N - k) of scipy.stats.beta.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize, stats


def zero_failure_runs(epsilon: float, beta: float) -> int:
    """The least N whose zero violations show P(violation) <= epsilon with confidence 1 - beta.

    Parameters
    ----------
    epsilon : the allowed violation probability, 0 < epsilon < 1
    beta : 1 - confidence, 0 < beta < 1

    Returns
    -------
    int : ceil(ln beta / ln(1 - epsilon)), checked against the bound 1 - beta^(1/N)
    """
    n = math.ceil(math.log(beta) / math.log1p(-epsilon))
    # the ceiling of a quotient of two rounded logarithms can land one off an integer
    # quotient; decide by the bound itself
    while n > 1 and -math.expm1(math.log(beta) / (n - 1)) <= epsilon:
        n -= 1
    while -math.expm1(math.log(beta) / n) > epsilon:
        n += 1
    return int(n)


def clopper_pearson_upper(k: int, n: int, beta: float) -> float:
    """One-sided Clopper-Pearson upper bound on a probability at confidence 1 - beta.

    Parameters
    ----------
    k : observed violations, 0 <= k <= n
    n : independent runs, n >= 1
    beta : 1 - confidence

    Returns
    -------
    float : the p with P(Binomial(n, p) <= k) = beta; 1 for k = n
    """
    k, n = int(k), int(n)
    if not 0 <= k <= n or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k = {k}, n = {n}")
    if k == n:
        return 1.0
    if k == 0:
        return float(-math.expm1(math.log(beta) / n))    # (1 - p)^n = beta
    f = lambda p: stats.binom.cdf(k, n, p) - beta        # noqa: E731 - falls from 1 - beta to -beta
    return float(optimize.brentq(f, 0.0, 1.0, xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=500))


def allowed_violations(n: int, epsilon: float, beta: float) -> int:
    """The most violations in n runs that still certify P(violation) <= epsilon: the largest
    k with p_U(k, n) <= epsilon, which is the largest k with P(Binomial(n, epsilon) <= k) <=
    beta (the binomial distribution function falls with p); -1 when even none do (n below
    :func:`zero_failure_runs`)."""
    n = int(n)
    k = int(stats.binom.ppf(beta, n, epsilon))
    # ppf gives the least k with cdf >= beta; step to the last one at or below beta
    while k >= 0 and stats.binom.cdf(k, n, epsilon) > beta:
        k -= 1
    while k + 1 <= n and stats.binom.cdf(k + 1, n, epsilon) <= beta:
        k += 1
    return k


def certification_power(n: int, epsilon: float, beta: float, p: float | None = None) -> float:
    """The probability that n runs certify a design whose true violation probability is p
    (default epsilon / 2): P(Binomial(n, p) <= allowed_violations(n, epsilon, beta))."""
    p = epsilon / 2.0 if p is None else float(p)
    k = allowed_violations(n, epsilon, beta)
    return 0.0 if k < 0 else float(stats.binom.cdf(k, int(n), p))


def verification_runs(epsilon: float, beta: float, power: float, limit: int = 50_000_000,
                      p: float | None = None) -> int:
    """The least N from :func:`zero_failure_runs` on whose test certifies a design whose true
    violation probability is p (default epsilon / 2) with at least the given probability.

    The power is a saw-tooth in N (it drops each time the allowed count steps up by one run
    too early), so the search walks N upwards: in growing blocks, each scored at once."""
    p = epsilon / 2.0 if p is None else float(p)
    n0 = zero_failure_runs(epsilon, beta)
    start, block = n0, max(64, n0 // 4)
    while start <= limit:
        n = np.arange(start, start + block)
        k = stats.binom.ppf(beta, n, epsilon).astype(np.int64)
        cdf = stats.binom.cdf(k, n, epsilon)
        k = np.where(cdf > beta, k - 1, k)
        k = np.where(stats.binom.cdf(k + 1, n, epsilon) <= beta, k + 1, k)
        pw = np.where(k >= 0, stats.binom.cdf(k, n, p), 0.0)
        hit = np.nonzero(pw >= power)[0]
        for i in hit:  # confirm with the scalar functions (the vectorised ppf may sit one off)
            if certification_power(int(n[i]), epsilon, beta, p) >= power:
                return int(n[i])
        start += block
        block *= 2
    raise ValueError(f"no sample of at most {limit:,} runs reaches power {power:g}")


def verdict(k: int, n: int, epsilon: float, confidence: float) -> tuple[bool, float, str]:
    """(certified, upper bound, the verdict in words) for k violations in n runs."""
    beta = 1.0 - confidence
    upper = clopper_pearson_upper(k, n, beta)
    figures = (f"k = {k:,} violation{'s' if k != 1 else ''} in N = {n:,} independent runs; the one-sided "
               f"Clopper-Pearson upper bound at confidence {confidence:g} is {upper:.4g}")
    if upper <= epsilon:
        return True, upper, f"P(violation) <= {epsilon:g} with confidence {confidence:g} ({figures})"
    return False, upper, f"not certified: {figures} > epsilon = {epsilon:g}"
