"""Variance-based sensitivity: first-order and total Sobol indices from a Saltelli design.

A study with ``uncertainty.sobol_indices: {base_runs: N}`` runs the N (d + 2) rows of
:func:`escooter_cli.uncertainty.saltelli_design`: base samples A and B, and AB_i (A with
input i from B) for each of the d sampled inputs. For an output y,

.. math::

    S_i = \\frac{\\mathrm{mean}_k\\, y(B)_k\\,(y(AB_i)_k - y(A)_k)}{V}, \\qquad
    S_{T,i} = \\frac{\\mathrm{mean}_k\\, (y(A)_k - y(AB_i)_k)^2 / 2}{V},

V the variance of y over the 2N rows of A and B, y centred on their mean first (Sobol and
Levitan 1999). S_i is the estimator of Saltelli et al. (2010, table 2 b), S_T,i Jansen's
(1999; table 2 f there). These are the estimators of ``scipy.stats.sobol_indices``
(``method="saltelli_2010"``), which computes the point estimates here, and the same
formulas as SALib's ``sobol.analyze``: SALib would add second-order indices (which need
N (2 d + 2) runs) and gives symmetric normal-approximation intervals; it brings nothing
the project needs and is not a dependency.

The 95 % intervals are bias-corrected and accelerated (BCa) bootstrap intervals over the
N base samples, resampled jointly across A, B and every AB_i (Efron 1987), as
``SobolResult.bootstrap`` computes them. Both estimators are ratios of means of per-sample
terms, so a resample costs one weighted sum of those terms and the jackknife of the
acceleration is exact in O(N); ``SobolResult.bootstrap``, which recomputes the estimator
on gathered rows and jackknifes it in O(N^2), needs minutes for a study's outputs at
N = 4096.

Falls. The outputs are max |theta| after the settle time, max |theta_dot| after it, peak
|tau| and the fall indicator (1 for a run that fell). A fallen run stops at the fall, so
its peaks are finite: it enters max |theta| at the fall angle (at least what it reached;
the output is max |theta| capped at the fall angle), and max |theta_dot| and peak |tau|
with the values measured up to the fall. The fall indicator's indices say which inputs
decide whether a run falls. An output that does not vary (no run fell) has no variance to
apportion: its indices are not computed, and the table says so.

Negative estimates of S_i (an effect too small for N base samples to resolve) are kept as
estimated, with their interval and a note, never clipped.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
from scipy import stats

from . import stats as st
from .uncertainty import SALTELLI_KEY, Design
from .units import DEG

#: Outputs whose indices are computed: runs.csv column -> description
OUTPUTS = {
    "theta_max_rad": "max |theta| after the settle time (a fall: the fall angle)",
    "theta_dot_max_rad_s": "max |theta_dot| after the settle time (a fall: up to the fall)",
    "tau_peak_Nm": "peak |tau| (a fall: up to the fall)",
    "fallen": "fall indicator (1: the run fell)",
}
CONFIDENCE = 0.95
COLUMNS = ["S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high", "sobol_interval", "sobol_note"]


# ----------------------------------------------------------------------------- estimators


def point_estimates(f_a: np.ndarray, f_b: np.ndarray, f_ab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S1 and ST (s, d) of s outputs from their values at A, B (s, N) and AB (d, s, N).

    The estimators of ``scipy.stats.sobol_indices(method="saltelli_2010")`` (see the module
    docstring). Outputs without variance must be left out by the caller: scipy reports
    them as 0.
    """
    f_a, f_b, f_ab = np.atleast_2d(f_a), np.atleast_2d(f_b), np.asarray(f_ab, float)
    res = stats.sobol_indices(func={"f_A": f_a, "f_B": f_b, "f_AB": f_ab}, n=f_a.shape[1])
    return np.asarray(res.first_order).reshape(f_a.shape[0], -1), np.asarray(res.total_order).reshape(
        f_a.shape[0], -1)


def _terms(f_a: np.ndarray, f_b: np.ndarray, f_ab: np.ndarray) -> np.ndarray:
    """Per base sample k, the terms whose means give both estimators: (N, 2 d s + 4 s).

    [b (ab_i - a)], [(a - ab_i)^2 / 2], a, a^2, b, b^2, all centred on the mean of A and B
    (as scipy does once, for the estimate and every resample).
    """
    mean = 0.5 * (f_a.mean(axis=-1) + f_b.mean(axis=-1))          # (s,)
    a = (f_a - mean[:, None]).T                                    # (N, s)
    b = (f_b - mean[:, None]).T
    ab = np.moveaxis(f_ab - mean[None, :, None], -1, 0)            # (N, d, s)
    first = b[:, None, :] * (ab - a[:, None, :])
    total = 0.5 * (a[:, None, :] - ab) ** 2
    n = a.shape[0]
    return np.concatenate([first.reshape(n, -1), total.reshape(n, -1), a, a * a, b, b * b], axis=1)


def _indices_from_means(m: np.ndarray, s: int, d: int) -> np.ndarray:
    """(..., 2, s, d) S1 and ST from means (..., 2 d s + 4 s) of :func:`_terms`."""
    ds = d * s
    first = m[..., :ds].reshape(*m.shape[:-1], d, s)
    total = m[..., ds:2 * ds].reshape(*m.shape[:-1], d, s)
    ma, ma2, mb, mb2 = (m[..., 2 * ds + j * s:2 * ds + (j + 1) * s] for j in range(4))
    # np.var of the 2N pooled values: E[x^2] - E[x]^2 (ddof 0, as scipy)
    var = 0.5 * (ma2 + mb2) - (0.5 * (ma + mb)) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([first / var[..., None, :], total / var[..., None, :]], axis=-3)   # (..., 2, d, s)
    return np.swapaxes(out, -1, -2)


def bootstrap_intervals(f_a: np.ndarray, f_b: np.ndarray, f_ab: np.ndarray, n_resamples: int,
                        rng: np.random.Generator, confidence: float = CONFIDENCE, batch: int = 50):
    """BCa bootstrap intervals of S1 and ST over the base samples.

    Parameters
    ----------
    f_a, f_b : (s, N) outputs at A and B; f_ab : (d, s, N) at AB_1 ... AB_d
    n_resamples : bootstrap resamples; rng : their generator

    Returns
    -------
    estimate, low, high : (2, s, d) arrays: [0] S1, [1] ST
    """
    f_a, f_b = np.atleast_2d(f_a), np.atleast_2d(f_b)
    s, n = f_a.shape
    d = f_ab.shape[0]
    T = _terms(f_a, f_b, f_ab)
    total = T.sum(axis=0)
    theta = _indices_from_means(total / n, s, d)                                    # (2, s, d)
    boot = np.empty((n_resamples, 2, s, d))
    p = np.full(n, 1.0 / n)
    for start in range(0, n_resamples, batch):
        k = min(batch, n_resamples - start)
        w = rng.multinomial(n, p, size=k).astype(float)                              # counts of each base sample
        boot[start:start + k] = _indices_from_means(w @ T / n, s, d)
    # acceleration from the jackknife: leave-one-out means are exact updates of the sum
    jack = np.empty((n, 2, s, d))
    for start in range(0, n, 4096):
        stop = min(n, start + 4096)
        jack[start:stop] = _indices_from_means((total - T[start:stop]) / (n - 1), s, d)
    low, high = _bca(theta, boot, jack, confidence)
    return theta, low, high


def _bca(theta: np.ndarray, boot: np.ndarray, jack: np.ndarray, confidence: float):
    """BCa interval ends (Efron 1987) of estimates theta from bootstrap (B, ...) and
    jackknife (n, ...) replicates; a degenerate bootstrap distribution gives [theta, theta]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        below = (boot < theta).mean(axis=0) + 0.5 * (boot == theta).mean(axis=0)
        z0 = stats.norm.ppf(below)
        dev = jack.mean(axis=0) - jack
        num = (dev ** 3).sum(axis=0)
        den = 6.0 * (dev ** 2).sum(axis=0) ** 1.5
        acc = np.where(den > 0, num / den, 0.0)
        z = stats.norm.ppf([(1 - confidence) / 2, (1 + confidence) / 2])
        ends = []
        for zq in z:
            alpha = stats.norm.cdf(z0 + (z0 + zq) / (1 - acc * (z0 + zq)))
            ends.append(alpha)
    flat_boot = boot.reshape(boot.shape[0], -1)
    out = []
    for alpha in ends:
        a = np.clip(np.nan_to_num(alpha.reshape(-1), nan=0.5), 0.0, 1.0)
        q = np.array([np.quantile(flat_boot[:, j], a[j]) for j in range(a.size)])
        out.append(q.reshape(theta.shape))
    degenerate = np.ptp(boot, axis=0) == 0
    low = np.where(degenerate, theta, out[0])
    high = np.where(degenerate, theta, out[1])
    return low, high


# ----------------------------------------------------------------------------- the study's table


def output_values(g: pd.DataFrame, fall_angle: float) -> dict[str, np.ndarray]:
    """The outputs of one controller's rows (ordered by run), falls entering as the module says."""
    fallen = g["fallen"].to_numpy(bool)
    theta = g["theta_max_rad"].to_numpy(float)
    return {
        "theta_max_rad": np.where(fallen, np.maximum(theta, fall_angle), theta),
        "theta_dot_max_rad_s": g["theta_dot_max_rad_s"].to_numpy(float),
        "tau_peak_Nm": g["tau_peak_Nm"].to_numpy(float),
        "fallen": fallen.astype(float),
    }


def _negative_note(v: float, lo: float, hi: float, n: int) -> str:
    text = (f"S1 estimated below 0 ({v:.3g}), shown as estimated, not clipped: a first-order effect too small for "
            f"{n} base samples to resolve")
    if lo <= 0.0 <= hi:
        return text + "; its interval includes 0"
    return text + "; even its interval lies below 0, so the estimator's error exceeds what the bootstrap shows: " \
                  "raise base_runs"


def sobol_frame(sc, runs: pd.DataFrame, design: Design, n_resamples: int | None = None) -> pd.DataFrame:
    """S1 and ST with BCa 95 % intervals per controller, output and sampled input.

    ``runs`` is the runs table of the whole Saltelli design (every row, every controller).
    """
    lay = design.saltelli
    n = lay.base_runs
    n_resamples = int(n_resamples or sc.uncertainty.sobol_indices.bootstrap)
    fall_angle = sc.analysis.fall_angle_deg * DEG
    method = f"BCa bootstrap {CONFIDENCE * 100:.0f} %, {n_resamples} resamples of the {n} base samples"
    rows = []
    for j, ctrl in enumerate(sc.controllers):
        g = runs[runs["controller"] == ctrl.name].sort_values("run")
        if len(g) != design.runs:
            raise ValueError(f"{ctrl.name}: {len(g)} rows for a Saltelli design of {design.runs} runs")
        dims = [(k, dim) for k, dim in enumerate(design.dims) if dim.controller is None or dim.applies_to(ctrl.name)]
        if not dims:
            continue
        values = output_values(g, fall_angle)
        n_fell = int(values["fallen"].sum())
        live, notes = [], {}
        for out, y in values.items():
            if not np.all(np.isfinite(y)):
                notes[out] = f"not computed: {int((~np.isfinite(y)).sum())} runs without a finite value"
            elif np.ptp(y) == 0:
                notes[out] = ("not computed: no run fell, so the fall indicator has no variance to apportion"
                              if out == "fallen" else f"not computed: {out} takes one value in every run")
            else:
                live.append(out)
        est = {}
        if live:
            Y = np.stack([values[o] for o in live])                                  # (s, runs)
            f_a, f_b = Y[:, lay.rows(0)], Y[:, lay.rows(1)]
            f_ab = np.stack([Y[:, lay.rows(2 + k)] for k, _ in dims])                # (d, s, N)
            rng = np.random.default_rng(np.random.SeedSequence(design.seed, spawn_key=(SALTELLI_KEY, 1, j)))
            s1, stot = point_estimates(f_a, f_b, f_ab)
            _, low, high = bootstrap_intervals(f_a, f_b, f_ab, n_resamples, rng)
            for i, out in enumerate(live):
                est[out] = (s1[i], stot[i], low[0, i], high[0, i], low[1, i], high[1, i])
        for out in values:
            fall_note = ""
            if n_fell and out != "fallen":
                fall_note = (f"{n_fell} of {design.runs} runs fell and enter at the fall angle" if out == "theta_max_rad"
                             else f"{n_fell} of {design.runs} runs fell and enter with the value before the fall")
            for c, (k, dim) in enumerate(dims):
                row = {"controller": ctrl.name, "output": out, "input": dim.column, "sobol_interval": method}
                if out not in est:
                    row.update({c_: np.nan for c_ in COLUMNS[:6]})
                    row["sobol_note"] = notes[out]
                else:
                    s1, stot, s1l, s1h, stl, sth = (float(x[c]) for x in est[out])
                    row.update({"S1": s1, "S1_low": s1l, "S1_high": s1h, "ST": stot, "ST_low": stl, "ST_high": sth})
                    parts = []
                    if s1 < 0:
                        parts.append(_negative_note(s1, s1l, s1h, n))
                    if s1 > sth and not (s1 < 0):
                        parts.append("S1 above ST: estimation error (for the true indices S1 <= ST)")
                    if fall_note:
                        parts.append(fall_note)
                    row["sobol_note"] = "; ".join(parts)
                rows.append(row)
    return pd.DataFrame(rows, columns=["controller", "output", "input"] + COLUMNS)


def _rank_rows(sc, runs_ab: pd.DataFrame, design: Design, outputs) -> pd.DataFrame:
    """Spearman and PRCC rows (as :func:`escooter_cli.montecarlo.sensitivity_frame`) for more outputs."""
    rows = []
    for ctrl in sc.controllers:
        g = runs_ab[runs_ab["controller"] == ctrl.name]
        dims = [d for d in design.dims if (d.controller is None or d.applies_to(ctrl.name)) and d.column in g]
        if not dims:
            continue
        X = np.column_stack([g[d.column].to_numpy(float) for d in dims])
        for out in outputs:
            y = g[out].to_numpy(float)
            pr = st.prcc_with_ci(X, y)
            for k, d in enumerate(dims):
                rho, lo, hi = st.spearman_with_ci(X[:, k], y)
                rows.append({"controller": ctrl.name, "output": out, "input": d.column,
                             "spearman": rho, "spearman_low": lo, "spearman_high": hi,
                             "prcc": pr[k, 0], "prcc_low": pr[k, 1], "prcc_high": pr[k, 2]})
    return pd.DataFrame(rows)


def add_sobol_indices(mc) -> None:
    """Complete a Monte Carlo result of a Saltelli design (in place).

    The Sobol indices join the rank correlations in ``mc.sensitivity``; the summary and the
    rank correlations are taken over the 2N independent rows of A and B only (an AB_i row
    repeats all but one input of its A row); ``mc.runs`` says where each row comes from.
    """
    from .montecarlo import sensitivity_frame, summary_frame

    sc, design = mc.scenario, mc.design
    lay = design.saltelli
    n, d = lay.base_runs, len(design.dims)
    base_rows = np.concatenate([lay.rows(0), lay.rows(1)])
    runs = mc.runs
    labels = np.array(["A", "B"] + [f"AB_{i + 1}" for i in range(d)])
    where = runs.columns.get_loc("replicate") + 1 if "replicate" in runs.columns else 2
    run_idx = runs["run"].to_numpy()
    runs.insert(where, "sobol_matrix", labels[lay.block[run_idx]])
    runs.insert(where + 1, "sobol_input", np.array([""] * 2 + [dim.key for dim in design.dims])[lay.block[run_idx]])
    runs.insert(where + 2, "base_sample", lay.base[run_idx])
    runs_ab = runs[np.isin(run_idx, base_rows)].reset_index(drop=True)
    mc.summary = summary_frame(sc, runs_ab, dataclasses.replace(design, plan="random"))
    rank = sensitivity_frame(sc, runs_ab, design)
    missing = [o for o in OUTPUTS if o not in set(rank["output"])]
    if missing:
        rank = pd.concat([rank, _rank_rows(sc, runs_ab, design, missing)], ignore_index=True)
    sob = sobol_frame(sc, runs, design)
    merged = rank.merge(sob, on=["controller", "output", "input"], how="outer")
    order = {c.name: i for i, c in enumerate(sc.controllers)}
    out_order = {o: i for i, o in enumerate(OUTPUTS)}
    in_order = {dim.column: i for i, dim in enumerate(design.dims)}
    merged = merged.sort_values(["controller", "output", "input"], key=lambda s: s.map(
        {**order, **out_order, **in_order}).fillna(len(order) + len(out_order) + len(in_order)), kind="stable")
    mc.sensitivity = merged.reset_index(drop=True)
    keys = ", ".join(dim.key for dim in design.dims)
    head = (f"Sobol indices: {n} base samples x ({d} sampled inputs + 2) = {design.runs} runs, Saltelli design (A and "
            f"B the halves of one scrambled Sobol sequence in {2 * d} dimensions), seed {design.seed}; the {d} "
            f"uncertain quantities are sampled independently ({keys})")
    notes = [head if note.startswith(f"{design.runs} runs, plan saltelli") else note for note in mc.notes]
    if head not in notes:
        notes.insert(0, head)
    notes.insert(1, f"mc_summary.csv and the rank correlations use the {2 * n} independent rows of A and B; the "
                    f"Sobol indices in sensitivity.csv use all {design.runs} (Saltelli 2010 S1, Jansen ST, BCa "
                    f"bootstrap 95 % intervals)")
    notes.insert(2, "falls in the Sobol indices: a fallen run enters max |theta| at the fall angle, max |theta_dot| "
                    "and peak |tau| with the values before the fall; the fall indicator has indices of its own")
    noisy = any(c.measurement.has_noise() for c in sc.controllers) or any(
        "noise_std" in dim.key for dim in design.dims + design.fixed)
    if noisy:
        notes.insert(3, "sensor noise in the Sobol indices: A and every AB_i row of a base sample share its noise "
                        "stream, B has its own; noise is not an input of the indices, its share of the variance is "
                        "in 1 - sum(S1) and in the total indices of the inputs it interacts with")
    mc.notes = notes
