"""The plant interface: the registry, and the paper's one-body plants as plain functions
against the roll equation written out."""

from __future__ import annotations

import numpy as np
import pytest

from escooter_cli import engine, model, plants
from escooter_cli.plants import one_body


def test_plant_registry_codes_and_interface():
    for entry in plants.PLANTS:
        assert plants.from_code(plants.code(entry.name)) is entry
        for name in plants.COMPILED + ("constants", "linear_terms"):
            assert callable(getattr(entry.module, name)), (entry.name, name)
        assert set(entry.module.PARAMETERS) <= set(engine.P)
    # the registry's names are the scenario's plant.type values that the engine runs
    assert plants.PLANTS.names()[:2] == ["paper", "karnopp"]
    assert plants.parameter_names()[:8] == ("mass", "com_height", "com_distance", "roll_inertia", "wheelbase",
                                            "gravity", "pitch_inertia", "yaw_inertia")
    with pytest.raises(ValueError, match=r"plant code 7.0 is not one of 0..\d"):
        plants.from_code(7.0)
    with pytest.raises(KeyError, match="unknown plant 'nope'"):
        plants.code("nope")


@pytest.mark.parametrize("sign", [model.CORRECTED, model.PAPER_AS_PRINTED])
def test_one_body_plants_are_the_paper_equations(sign):
    """M theta'' = tau + C cos theta + G sin theta, C = m h r psi'' + m h psi' (v + sigma h psi' sin theta),
    psi' = v kappa, psi'' = v kappa' + v' kappa, kappa = alpha x / w_b; sigma = +1 corrected,
    -1 as printed. The plant's functions, called as plain numpy functions."""
    rng = np.random.default_rng(4)
    n = 50
    cols = {"mass": rng.uniform(8, 30, n), "com_height": rng.uniform(0.2, 0.6, n),
            "com_distance": rng.uniform(0.3, 0.9, n), "roll_inertia": rng.uniform(0.2, 1.5, n),
            "wheelbase": rng.uniform(0.6, 1.2, n), "gravity": np.full(n, 9.81), "alpha": rng.uniform(0.6, 1.2, n),
            "sign": np.full(n, sign)}
    entry = plants.PLANTS["paper"]
    P = plants.constant_table(entry, cols.__getitem__)
    m, h, r, wb, g, I, alpha = (cols[k] for k in ("mass", "com_height", "com_distance", "wheelbase", "gravity",
                                                 "roll_inertia", "alpha"))
    v, vd, x, y = rng.uniform(0.5, 6, n), rng.normal(size=n), rng.normal(0, 0.2, n), rng.normal(0, 0.3, n)
    th, om, tau = rng.uniform(-0.8, 0.8, n), rng.normal(size=n), rng.normal(0, 30, n)
    kappa, kappa_dot = alpha * x / wb, alpha * y / wb
    psid, psidd = v * kappa, v * kappa_dot + vd * kappa
    C = m * h * r * psidd + m * h * psid * (v + sign * h * psid * np.sin(th))
    expected = (tau + C * np.cos(th) + m * g * h * np.sin(th)) / (I + m * h * h)
    i = np.arange(n)
    c = one_body.coefficients(P, i, (v, vd, x, y))
    acc, c_true, further = one_body.acceleration(P, i, c, np.sin(th), np.cos(th), om, (), tau)
    assert acc == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert c_true == pytest.approx(C, rel=1e-12, abs=1e-12) and further == ()
    c1, c2 = one_body.disturbance_coefficients(P, i, c)
    assert c1 + c2 * np.sin(th) == pytest.approx(C, rel=1e-12, abs=1e-12)
    M_q, D = one_body.roll_terms(P, i, c, np.sin(th), np.cos(th), om, ())
    assert D == pytest.approx(C * np.cos(th) + m * g * h * np.sin(th), rel=1e-12, abs=1e-12)
    assert M_q == pytest.approx(I + m * h * h, rel=1e-12)
    out = one_body.acceleration_from(P, i, c, np.sin(th), np.cos(th), om, (), (M_q, D), tau)
    assert np.array_equal(out[0], acc) and np.array_equal(out[1], c_true)
    M, G = one_body.linear_terms(cols.__getitem__)
    assert M == pytest.approx(I + m * h * h) and G == pytest.approx(m * g * h)
    assert one_body.initial_states(P, i) == ()
