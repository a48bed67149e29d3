"""Sobol indices: the estimators against the Ishigami function's analytic indices, the
Saltelli design and its noise streams against a function with a known noise interaction,
and a whole study (PD on a steady circle) against indices computed by quadrature."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy import stats
from scipy.stats import qmc

from escooter_cli import sobol
from escooter_cli.chunks import noise_stream
from escooter_cli.errors import ScenarioError
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import dump_scenario, scenario_from_dict
from escooter_cli.uncertainty import saltelli_design, saltelli_layout

import yaml

from .conftest import study_dict, write_yaml

DEG = np.pi / 180

# ----------------------------------------------------------------------------- Ishigami


def ishigami(x, a=7.0, b=0.1):
    return np.sin(x[..., 0]) + a * np.sin(x[..., 1]) ** 2 + b * x[..., 2] ** 4 * np.sin(x[..., 0])


def ishigami_exact(a=7.0, b=0.1):
    """Analytic first-order and total indices of the Ishigami function (inputs U(-pi, pi))."""
    v1 = 0.5 * (1 + b * np.pi ** 4 / 5) ** 2
    v2 = a ** 2 / 8
    v13 = b ** 2 * np.pi ** 8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def _ishigami_blocks(n, seed):
    ab = qmc.Sobol(6, scramble=True, rng=np.random.default_rng(seed)).random(n)
    u, lay, _ = saltelli_layout(ab[:, :3], ab[:, 3:])
    y = ishigami(-np.pi + 2 * np.pi * u)
    return y[lay.rows(0)][None], y[lay.rows(1)][None], np.stack([y[lay.rows(2 + i)] for i in range(3)])[:, None]


def test_ishigami_analytic_values():
    s1, st_ = ishigami_exact()
    assert np.allclose(s1, [0.3139, 0.4424, 0.0], atol=5e-5)
    assert np.allclose(st_, [0.5576, 0.4424, 0.2437], atol=5e-5)


@pytest.mark.slow
def test_ishigami_indices_and_intervals():
    s1_x, st_x = ishigami_exact()
    f_a, f_b, f_ab = _ishigami_blocks(2 ** 13, seed=3)
    s1, st_ = sobol.point_estimates(f_a, f_b, f_ab)
    assert np.abs(s1[0] - s1_x).max() < 0.01
    assert np.abs(st_[0] - st_x).max() < 0.01
    est, low, high = sobol.bootstrap_intervals(f_a, f_b, f_ab, 1000, np.random.default_rng(1))
    # the moment form of the bootstrap reproduces scipy's point estimates
    assert np.allclose(est[0, 0], s1[0], rtol=1e-12, atol=1e-14)
    assert np.allclose(est[1, 0], st_[0], rtol=1e-12, atol=1e-14)
    assert np.all(low <= est) and np.all(est <= high)
    # iid-bootstrap widths (the scrambled Sobol points are better than iid, so these are conservative)
    assert np.all(high - low < 0.1) and np.all(high - low > 0.002)


def test_bootstrap_intervals_cover_the_truth():
    """Coverage of the 95 % BCa intervals over repeated small designs (N = 128)."""
    s1_x, st_x = ishigami_exact()
    hits, total = 0, 0
    for seed in range(60):
        f_a, f_b, f_ab = _ishigami_blocks(128, seed=100 + seed)
        _, low, high = sobol.bootstrap_intervals(f_a, f_b, f_ab, 400, np.random.default_rng(seed))
        truth = np.stack([s1_x, st_x])[:, None, :]
        hits += int(((low <= truth) & (truth <= high)).sum())
        total += truth.size
    # 6 x 60 intervals; binomial(360, 0.95) has 2.5 % quantile 335 (93 %)
    assert hits / total > 0.88, hits / total


def test_bca_against_scipy_bootstrap():
    """Same intervals as SobolResult.bootstrap (BCa), up to the resampling noise."""
    f_a, f_b, f_ab = _ishigami_blocks(256, seed=5)
    _, low, high = sobol.bootstrap_intervals(f_a, f_b, f_ab, 4000, np.random.default_rng(2))
    ref = stats.sobol_indices(func={"f_A": f_a, "f_B": f_b, "f_AB": f_ab}, n=256).bootstrap(n_resamples=4000)
    for k, r in enumerate((ref.first_order, ref.total_order)):
        width = r.confidence_interval.high - r.confidence_interval.low
        assert np.all(np.abs(low[k, 0] - r.confidence_interval.low) < 0.1 * width)
        assert np.all(np.abs(high[k, 0] - r.confidence_interval.high) < 0.1 * width)


# ----------------------------------------------------------------------------- the design and its noise


def _two_inputs(base_runs=1024, seed=0):
    d = copy.deepcopy(study_dict("steady_circle"))
    d["uncertainty"] = {"seed": seed, "sobol_indices": {"base_runs": base_runs},
                        "parameters": {"scooter.mass": {"distribution": "uniform", "low": 10.0, "high": 20.0},
                                       "scooter.com_height": {"distribution": "uniform", "low": 0.3, "high": 0.4}}}
    return scenario_from_dict(d)


def test_saltelli_rows_and_noise_streams():
    sc = _two_inputs(8)
    des = saltelli_design(sc)
    lay = des.saltelli
    assert des.runs == 8 * 4 and des.values.shape == (32, 2)
    A, B = des.u[lay.rows(0)], des.u[lay.rows(1)]
    for i in range(2):
        ab = des.u[lay.rows(2 + i)]
        assert np.array_equal(ab[:, i], B[:, i]) and np.array_equal(np.delete(ab, i, 1), np.delete(A, i, 1))
    assert np.array_equal(des.noise_runs, np.r_[np.arange(8), 8 + np.arange(8), np.arange(8), np.arange(8)])
    # A and B are the halves of one scrambled Sobol sequence: balanced in every column
    assert np.allclose(np.sort(np.floor(A[:, 0] * 8)), np.arange(8))


def test_noise_keyed_by_base_sample_gives_the_true_indices():
    """Y = X1 w + X2, X ~ U(-1, 1), w the row's noise: S1 = (0, 1/2), ST = (1/2, 1/2).

    With A's noise in B too, S1_1 would come out as 1/2 (the interaction of X1 with the
    noise); with a noise stream per row, ST_2 would come out as 1.
    """
    sc = _two_inputs(4096, seed=4)
    des = saltelli_design(sc)
    lay = des.saltelli
    x = 2.0 * des.u - 1.0
    w = np.array([noise_stream(des.seed, int(k), 0).standard_normal() for k in des.noise_runs])
    y = x[:, 0] * w + x[:, 1]
    f_a, f_b = y[lay.rows(0)][None], y[lay.rows(1)][None]
    f_ab = np.stack([y[lay.rows(2)], y[lay.rows(3)]])[:, None]
    s1, st_ = sobol.point_estimates(f_a, f_b, f_ab)
    assert np.allclose(s1[0], [0.0, 0.5], atol=0.04), s1
    assert np.allclose(st_[0], [0.5, 0.5], atol=0.04), st_


# ----------------------------------------------------------------------------- a study against quadrature

V, R, G0 = 4.0, 10.0, 9.81
LIMITS = {"scooter.mass": (10.0, 24.0), "scooter.com_height": (0.25, 0.45), "controllers.PD.kp": (250.0, 450.0)}


def steady_lean(m, h, kp):
    """Steady lean of PD on a circle at constant speed: K_p theta = C cos theta + G sin theta,
    C = m h psi_dot (v + h psi_dot sin theta), psi_dot = v / R (Newton, to round-off)."""
    wz = V / R
    th = m * h * wz * V / (kp - m * G0 * h)
    for _ in range(50):
        s, c = np.sin(th), np.cos(th)
        f = kp * th - m * h * (wz * (V + h * wz * s) * c + G0 * s)
        df = kp - m * h * (wz * h * wz * c * c - wz * (V + h * wz * s) * s + G0 * c)
        th = th - f / df
    return th


def quadrature_indices(n=40):
    """S1 and ST of the steady lean over the uniform box LIMITS, by Gauss-Legendre quadrature."""
    xg, wg = np.polynomial.legendre.leggauss(n)
    nodes = [lo + (hi - lo) * (xg + 1) / 2 for lo, hi in LIMITS.values()]
    w = wg / 2
    M, H, KP = np.meshgrid(*nodes, indexing="ij")
    Y = steady_lean(M, H, KP)
    W = w[:, None, None] * w[None, :, None] * w[None, None, :]
    mean = (W * Y).sum()
    var = (W * (Y - mean) ** 2).sum()
    s1, st_ = [], []
    for i in range(3):
        others = tuple(k for k in range(3) if k != i)
        cond = (W * Y).sum(axis=others) / w                     # E[Y | x_i] at the nodes of x_i
        s1.append((w * (cond - mean) ** 2).sum() / var)
        mean_i = (np.expand_dims(w, others) * Y).sum(axis=i, keepdims=True)
        st_.append((W * (Y - mean_i) ** 2).sum() / var)        # E[Var(Y | x_~i)]
    return np.array(s1), np.array(st_)


def circle_dict(base_runs, noise_deg=0.0, seed=1):
    params = {k: {"distribution": "uniform", "low": lo, "high": hi} for k, (lo, hi) in LIMITS.items()}
    params["initial.roll_deg"] = {"distribution": "uniform", "low": -5.0, "high": 5.0}
    ctrl = {"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0}
    if noise_deg:
        ctrl["measurement"] = {"roll_noise_std_deg": noise_deg}
    return {
        "title": "PD on a steady circle", "duration": 16.0, "time_step": 0.005,
        "initial": {"roll_deg": 0.0},
        "inputs": {"path": {"type": "circle", "radius": R}, "speed": {"type": "constant", "speed": V}},
        "analysis": {"settle_time": 12.0},
        "controllers": [ctrl],
        "uncertainty": {"seed": seed, "reservoir": 0, "sobol_indices": {"base_runs": base_runs, "bootstrap": 500},
                        "parameters": params},
    }


def test_quadrature_reference_converged():
    a, b = quadrature_indices(24), quadrature_indices(40)
    assert np.allclose(a[0], b[0], atol=1e-10) and np.allclose(a[1], b[1], atol=1e-10)
    assert np.isclose(steady_lean(14.0, 0.34, 300.0), 0.03013, atol=1e-4)


@pytest.fixture(scope="module")
def circle_study():
    return run_montecarlo(scenario_from_dict(circle_dict(2048)))


@pytest.mark.slow
def test_steady_circle_indices_against_quadrature(circle_study):
    mc = circle_study
    # the simulated max |theta| is the steady lean of each run's inputs
    r = mc.runs
    lean = steady_lean(r["scooter.mass_kg"], r["scooter.com_height_m"], r["controllers.PD.kp_Nm_rad"])
    assert np.allclose(r["theta_max_rad"], lean, rtol=1e-7)
    s1_x, st_x = quadrature_indices()
    s = mc.sensitivity.set_index(["output", "input"])
    cols = ["scooter.mass_kg", "scooter.com_height_m", "controllers.PD.kp_Nm_rad"]
    got = s.loc["theta_max_rad"].loc[cols]
    assert np.allclose(got["S1"], s1_x, atol=0.01), (got["S1"].to_numpy(), s1_x)
    assert np.allclose(got["ST"], st_x, atol=0.01), (got["ST"].to_numpy(), st_x)
    assert np.all(got["S1_low"] <= got["S1"]) and np.all(got["S1"] <= got["S1_high"])
    # the initial roll has decayed: no effect on the steady lean
    roll = s.loc[("theta_max_rad", "initial.roll_deg")]
    assert abs(roll["ST"]) < 1e-8 and abs(roll["S1"]) < 1e-3
    # no run falls: the fall indicator has no variance to apportion, and says so
    fall = s.loc["fallen"]
    assert fall["S1"].isna().all() and fall["sobol_note"].str.contains("no run fell").all()
    # estimates below 0 stay as estimated, with a note (the decayed initial roll has some)
    neg = mc.sensitivity[mc.sensitivity["S1"] < 0]
    assert len(neg) > 0 and neg["sobol_note"].str.contains("shown as estimated, not clipped").all()
    assert (neg["S1_low"] <= neg["S1"]).all()
    # rank correlations beside the indices, from the 2N rows of A and B
    assert s.loc[("theta_max_rad", "scooter.mass_kg"), "spearman"] > 0.5
    assert (mc.summary.loc[mc.summary["metric"] == "theta_max_rad", "n"] == 2 * 2048).all()
    assert mc.notes[0].startswith("Sobol indices: 2048 base samples x (4 sampled inputs + 2) = 12288 runs")


@pytest.mark.slow
def test_noise_does_not_enter_as_an_input():
    """With roll-sensor noise, the decayed initial roll keeps ST = 0: the rows of one base
    sample share their noise; with a stream per row it would take the noise's share."""
    mc = run_montecarlo(scenario_from_dict(circle_dict(256, noise_deg=0.5)))
    s = mc.sensitivity.set_index(["output", "input"])
    assert abs(s.loc[("theta_max_rad", "initial.roll_deg"), "ST"]) < 1e-6
    assert s.loc[("theta_max_rad", "scooter.mass_kg"), "ST"] > 0.1
    assert any("sensor noise in the Sobol indices" in n for n in mc.notes)


# ----------------------------------------------------------------------------- the scenario keys


def test_sobol_scenario_round_trips_without_runs():
    sc = scenario_from_dict(circle_dict(64))
    text = dump_scenario(sc)
    assert "runs: 1000" not in text and "base_runs: 64" in text
    assert scenario_from_dict(yaml.safe_load(text)) == sc


@pytest.mark.parametrize("change, message", [
    (lambda u: u["sobol_indices"].update(base_runs=100),
     "uncertainty.sobol_indices.base_runs: base_runs must be a power of two (the Sobol points keep their balance only "
     "then), got 100; use 64 or 128"),
    (lambda u: u.update(runs=500),
     "uncertainty: runs cannot be given together with sobol_indices"),
    (lambda u: u.update(parameters={"scooter.mass": {"distribution": "fixed", "value": 15.0}}),
     "uncertainty: sobol_indices needs at least one sampled (not fixed) parameter"),
])
def test_bad_sobol_keys_are_refused(cli, tmp_path, change, message):
    d = circle_dict(64)
    change(d["uncertainty"])
    with pytest.raises(ScenarioError, match=message.replace("(", r"\(").replace(")", r"\)")):
        scenario_from_dict(d)
    out = tmp_path / "o"
    res = cli("simulate", write_yaml(tmp_path / "s.yaml", d), "--out", out)
    assert res.exit_code == 2 and len(res.stderr.strip().splitlines()) == 1 and message in res.stderr
    assert not out.exists()


def test_runs_option_with_sobol_indices_is_refused(cli, tmp_path):
    out = tmp_path / "o"
    res = cli("simulate", write_yaml(tmp_path / "s.yaml", circle_dict(64)), "--runs", "100", "--out", out)
    assert res.exit_code == 2
    assert res.stderr.strip() == ("error: --runs: cannot be combined with uncertainty.sobol_indices, whose design runs "
                                  "base_runs x (d + 2) = 64 x 6 = 384 runs; change base_runs instead")
    assert not out.exists()
