"""Statistics for Monte Carlo results: quantiles, intervals, standard errors, rank correlations."""

from __future__ import annotations

import numpy as np

#: the standard normal's 97.5 % quantile, scipy.stats.norm.ppf(0.975) (a test checks it;
#: scipy.stats, imported by the functions that need it, is half a second of every import)
Z95 = 1.959963984540054


def wilson_interval(successes, n, z: float = Z95):
    """Wilson score interval for a binomial proportion (vectorised).

    .. math:: \\frac{\\hat p + z^2/2n \\pm z\\sqrt{\\hat p(1-\\hat p)/n + z^2/4n^2}}{1 + z^2/n}
    """
    k = np.asarray(successes, float)
    n = np.asarray(n, float)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = np.where(k == 0, 0.0, np.clip(centre - half, 0.0, 1.0))  # exact ends: no rounding residue
    hi = np.where(k == n, 1.0, np.clip(centre + half, 0.0, 1.0))
    return (float(lo), float(hi)) if np.ndim(lo) == 0 else (lo, hi)


def mean_standard_error(x: np.ndarray, replicate: np.ndarray | None = None) -> float:
    """Standard error of the mean: s / sqrt(n) for independent runs, or, for randomised
    designs (Latin hypercube, Sobol), the spread of the replicate means / sqrt(R)."""
    x = np.asarray(x, float)
    if replicate is None or np.unique(replicate).size < 2:
        return float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    reps = np.unique(replicate)
    means = np.array([x[replicate == r].mean() for r in reps])
    return float(np.std(means, ddof=1) / np.sqrt(reps.size))


def spearman_with_ci(x: np.ndarray, y: np.ndarray, z: float = Z95):
    """Spearman's rho with a Fisher-z 95 % interval (standard error 1.03 / sqrt(n - 3),
    Fieller, Hartley and Pearson 1957). nan when either variable is constant."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = x.size
    if n < 4 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan"), float("nan"), float("nan")
    from scipy import stats

    rho = float(stats.spearmanr(x, y).statistic)
    r = np.clip(rho, -0.999999, 0.999999)
    se = 1.03 / np.sqrt(n - 3)
    zr = np.arctanh(r)
    return rho, float(np.tanh(zr - z * se)), float(np.tanh(zr + z * se))


def prcc_with_ci(X: np.ndarray, y: np.ndarray, z: float = Z95):
    """Partial rank correlation of each column of X with y, controlling for the others.

    Ranks are regressed on the other inputs' ranks; the residuals are correlated. Interval
    by Fisher's z with standard error 1 / sqrt(n - 3 - (k - 1)). Columns that are constant
    give nan.
    """
    X = np.asarray(X, float)
    y = np.asarray(y, float)
    n, k = X.shape
    out = np.full((k, 3), np.nan)
    if n < k + 4 or np.ptp(y) == 0:
        return out
    from scipy import stats

    R = np.column_stack([stats.rankdata(X[:, j]) for j in range(k)])
    ry = stats.rankdata(y)
    live = np.array([np.ptp(X[:, j]) > 0 for j in range(k)])
    for j in range(k):
        if not live[j]:
            continue
        others = [i for i in range(k) if i != j and live[i]]
        A = np.column_stack([np.ones(n)] + [R[:, i] for i in others])
        rx = R[:, j] - A @ np.linalg.lstsq(A, R[:, j], rcond=None)[0]
        rr = ry - A @ np.linalg.lstsq(A, ry, rcond=None)[0]
        denom = np.sqrt((rx @ rx) * (rr @ rr))
        if denom == 0:
            continue
        rho = float(rx @ rr / denom)
        se = 1.0 / np.sqrt(max(n - 3 - len(others), 1))
        zr = np.arctanh(np.clip(rho, -0.999999, 0.999999))
        out[j] = rho, np.tanh(zr - z * se), np.tanh(zr + z * se)
    return out


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n of ``x``, ties given their average rank: ``scipy.stats.rankdata(x)``,
    the same numbers (all nan when any value is nan, as there), in about half its memory
    (the sort order, the result and one temporary of n values, where rankdata makes some
    seven), for the rank correlations of many runs."""
    x = np.asarray(x, float).ravel()
    n = x.size
    if n == 0:
        return np.empty(0)
    if np.isnan(x).any():
        return np.full(n, np.nan)
    order = np.argsort(x)
    xs = x[order]
    new = np.empty(n, bool)
    new[0] = True
    np.not_equal(xs[1:], xs[:-1], out=new[1:])
    del xs
    out = np.empty(n)
    if new.all():   # no ties: the rank is the place in the sorted order
        out[order] = np.arange(1.0, n + 1.0)
        return out
    starts = np.flatnonzero(new)
    del new
    ends = np.append(starts[1:], n)
    # a tie group at sorted places start..end - 1 has ranks start + 1..end: their mean
    out[order] = np.repeat((starts + ends + 1) * 0.5, ends - starts)
    return out


QUANTILES = (0.05, 0.50, 0.95, 0.99)


def describe(x: np.ndarray, replicate: np.ndarray | None = None) -> dict[str, float]:
    """mean, std, quantiles, standard error of the mean and its 95 % interval."""
    x = np.asarray(x, float)
    q = np.quantile(x, QUANTILES)
    se = mean_standard_error(x, replicate)
    m = float(x.mean())
    return {"n": int(x.size), "mean": m, "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0,
            "q05": float(q[0]), "q50": float(q[1]), "q95": float(q[2]), "q99": float(q[3]),
            "mean_se": se, "ci_low": m - Z95 * se, "ci_high": m + Z95 * se}
