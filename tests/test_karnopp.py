"""Karnopp's roll equation against a symbolic derivation from the one-body Lagrangian.

The body's full central inertia tensor diag(I_theta, I_yy, I_zz) in its principal axes
(x forward, y lateral, z up when upright): the paper's model keeps only I_theta (and a
constant yaw inertia), Karnopp's (Vehicle Stability, 2004) keeps the yaw-pitch term.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from escooter_cli import model


@pytest.fixture(scope="module")
def residual():
    """tau = d/dt dL/dtheta_d - dL/dtheta for the paper's COM kinematics and the rotating tensor.

    COM: P = (p_x + r cos psi + h sin th sin psi, p_y + r sin psi - h sin th cos psi, h cos th),
    p_dot = v (cos psi, sin psi) (the rear contact follows the path). Angular velocity: yaw
    about the vertical, roll about the heading; in the body's axes (rolled by theta about
    x) omega = (th_d, psi_d sin th, psi_d cos th) up to the signs of y and z, which the
    squares below do not see.
    """
    t = sp.symbols("t")
    m, h, r, g, Ix, Iy, Iz = sp.symbols("m h r g I_x I_y I_z", positive=True)
    th, psi, v = (sp.Function(n)(t) for n in ("theta", "psi", "v"))
    px, py = sp.Function("p_x")(t), sp.Function("p_y")(t)
    X = px + r * sp.cos(psi) + h * sp.sin(th) * sp.sin(psi)
    Y = py + r * sp.sin(psi) - h * sp.sin(th) * sp.cos(psi)
    Z = h * sp.cos(th)
    sub_p = {px.diff(t): v * sp.cos(psi), py.diff(t): v * sp.sin(psi)}
    V = [c.diff(t).subs(sub_p) for c in (X, Y, Z)]
    # the body frame: R = Rz(psi) Rx(theta); omega in body axes from R^T R_dot
    Rz = sp.Matrix([[sp.cos(psi), -sp.sin(psi), 0], [sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])
    Rx = sp.Matrix([[1, 0, 0], [0, sp.cos(th), -sp.sin(th)], [0, sp.sin(th), sp.cos(th)]])
    R = Rz * Rx
    W = sp.simplify(R.T * R.diff(t))
    om = sp.Matrix([W[2, 1], W[0, 2], W[1, 0]])
    T = sp.Rational(1, 2) * m * sum(c**2 for c in V) + sp.Rational(1, 2) * (Ix * om[0]**2 + Iy * om[1]**2
                                                                           + Iz * om[2]**2)
    L = T - m * g * h * sp.cos(th)
    el = sp.diff(L.diff(th.diff(t)), t) - L.diff(th)
    el = el.subs({px.diff(t, 2): sp.diff(v * sp.cos(psi), t), py.diff(t, 2): sp.diff(v * sp.sin(psi), t)})
    el = el.subs(sub_p)
    s = sp.symbols("th thd thdd psi psid psidd v vd")
    el = el.subs({th.diff(t, 2): s[2], th.diff(t): s[1], psi.diff(t, 2): s[5], psi.diff(t): s[4],
                  v.diff(t): s[7]}).subs({th: s[0], psi: s[3], v: s[6]})
    return sp.lambdify((m, h, r, g, Ix, Iy, Iz) + s, sp.simplify(el), "numpy")


def test_karnopp_term_from_the_lagrangian_with_the_full_inertia_tensor(residual):
    """M th'' = tau + C cos th + G sin th + (I_yy - I_zz) psi'^2 sin th cos th (corrected C)."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        m, h, r, g = rng.uniform(5, 30), rng.uniform(0.1, 1.0), rng.uniform(0, 1), rng.uniform(9, 10)
        Ix, Iy, Iz = rng.uniform(0.1, 2, 3)
        th, thd, thdd = rng.uniform(-1.3, 1.3), rng.normal(0, 2), rng.normal(0, 5)
        psi, psid, psidd, v, vd = rng.uniform(-3, 3), rng.normal(0, 2), rng.normal(0, 2), rng.uniform(0, 8), rng.normal()
        tau = residual(m, h, r, g, Ix, Iy, Iz, th, thd, thdd, psi, psid, psidd, v, vd)
        M = model.total_roll_inertia(Ix, m, h)
        C = model.centrifugal_torque(m, h, r, psid, psidd, v, np.sin(th), model.CORRECTED)
        G = model.gravity_torque(m, h, g)
        k = model.karnopp_torque(Iy, Iz, psid, np.sin(th), np.cos(th))
        assert model.roll_acceleration(np.cos(th), np.sin(th), tau + k, M, C, G) == pytest.approx(thdd, rel=1e-9,
                                                                                                  abs=1e-9)


def test_karnopp_term_vanishes_for_equal_moments_and_is_bounded():
    rng = np.random.default_rng(3)
    assert model.karnopp_torque(0.8, 0.8, 3.0, 0.5, 0.8) == 0.0
    for _ in range(100):
        iy, iz, psid, th = rng.uniform(0, 3), rng.uniform(0, 3), rng.normal(0, 3), rng.uniform(-3, 3)
        assert abs(model.karnopp_torque(iy, iz, psid, np.sin(th), np.cos(th))) <= \
            model.karnopp_torque_bound(iy, iz, psid) * (1 + 1e-12)
    # attained at 45 degrees
    assert model.karnopp_torque(2.0, 0.5, 2.0, np.sin(np.pi / 4), np.cos(np.pi / 4)) == pytest.approx(
        model.karnopp_torque_bound(2.0, 0.5, 2.0))


# ----------------------------------------------------------------------------- the karnopp plant in the engine


def _karnopp_scenario(h, pitch=0.9, yaw=0.4, duration=6.0):
    """PD on the paper's scooter, a sinusoidal handlebar angle at a sinusoidal speed (smooth
    inputs, so that RK4 shows its order), Karnopp's plant with I_yy - I_zz = 0.5 kg m^2."""
    from escooter_cli import scenario_from_dict

    return scenario_from_dict({
        "duration": duration, "time_step": h,
        "scooter": {"mass": 14.0, "com_height": 0.34, "com_distance": 0.63, "roll_inertia": 0.54, "wheelbase": 0.84},
        "plant": {"type": "karnopp", "pitch_inertia": pitch, "yaw_inertia": yaw},
        "initial": {"roll_deg": 8.0, "roll_rate_deg_s": -20.0},
        "inputs": {"speed": {"type": "sinusoid", "mean": 4.0, "amplitude": 1.5, "angular_frequency_rad_s": 0.7,
                             "phase_deg": 0.0},
                   "steering": {"type": "sine", "amplitude_deg": 15.0, "frequency_hz": 0.4, "offset_deg": 5.0}},
        "analysis": {"settle_time": 0.0, "output_interval": 0.04},
        "controllers": [{"name": "PD", "law": "pd", "kp": 120.0, "kd": 20.0}],
    })


def _karnopp_reference(sc, t_eval):
    """solve_ivp (DOP853, rtol 1e-10) of Karnopp's roll equation written out here:
    (I + m h^2) theta'' = tau + C cos + m g h sin + (I_yy - I_zz) psi'^2 sin cos, C corrected,
    psi' = v tan(delta) / w, tau = -K_p theta - K_d theta'."""
    from scipy.integrate import solve_ivp

    s, pl, c = sc.scooter, sc.plant, sc.controllers[0]
    sp, st = sc.inputs.speed, sc.inputs.steering
    m, h, r, w, g = s.mass, s.com_height, s.com_distance, s.wheelbase, sc.gravity
    a, f, off = np.radians(st.amplitude_deg), 2 * np.pi * st.frequency_hz, np.radians(st.offset_deg)

    def rhs(t, y):
        th, om = y
        v = sp.mean + sp.amplitude * np.sin(sp.angular_frequency_rad_s * t)
        vd = sp.amplitude * sp.angular_frequency_rad_s * np.cos(sp.angular_frequency_rad_s * t)
        d, dd = off + a * np.sin(f * t), a * f * np.cos(f * t)
        psid = v * np.tan(d) / w
        psidd = (vd * np.tan(d) + v * dd / np.cos(d) ** 2) / w
        C = m * h * r * psidd + m * h * psid * (v + h * psid * np.sin(th))
        tau = -c.kp * th - c.kd * om
        extra = (pl.pitch_inertia - pl.yaw_inertia) * psid**2 * np.sin(th) * np.cos(th)
        return [om, (tau + C * np.cos(th) + m * g * h * np.sin(th) + extra) / (s.roll_inertia + m * h * h)]

    y0 = [np.radians(sc.initial.roll_deg), np.radians(sc.initial.roll_rate_deg_s)]
    sol = solve_ivp(rhs, (0.0, sc.duration), y0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    return sol.y


def test_karnopp_plant_against_a_high_accuracy_reference_with_rk4_order():
    from escooter_cli import simulate

    errors = []
    for h in (0.02, 0.01, 0.005):
        res = simulate(_karnopp_scenario(h))
        ts = res.timeseries
        ref = _karnopp_reference(res.scenario, ts["time_s"].to_numpy())
        errors.append(max(np.max(np.abs(ts["theta_rad"].to_numpy() - ref[0])),
                          np.max(np.abs(ts["theta_dot_rad_s"].to_numpy() - ref[1])) * 0.1))
    assert errors[-1] < 1e-7
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 3.7) & (orders < 4.4)), (errors, orders)
    # the term matters here: the paper plant's run differs by far more than the error
    paper = _karnopp_scenario(0.005)
    paper = paper.model_copy(update={"plant": paper.plant.__class__.model_validate(
        {"type": "karnopp", "pitch_inertia": 0.6, "yaw_inertia": 0.6})})
    assert np.max(np.abs(simulate(paper).timeseries["theta_rad"].to_numpy() - ts["theta_rad"].to_numpy())) > 1e-4


def test_karnopp_plant_with_equal_moments_is_the_paper_plant_bit_for_bit():
    from escooter_cli import scenario_from_dict, simulate

    from .conftest import study_dict

    data = study_dict("paper")
    data.pop("uncertainty", None)
    paper = simulate(scenario_from_dict(data))
    data["plant"] = {"type": "karnopp", "pitch_inertia": 0.7, "yaw_inertia": 0.7}
    karnopp = simulate(scenario_from_dict(data))
    for a, b in ((paper.summary, karnopp.summary), (paper.timeseries, karnopp.timeseries),
                 (paper.bounds, karnopp.bounds)):
        num = a.select_dtypes("number").columns
        np.testing.assert_array_equal(a[num].to_numpy(), b[num].to_numpy())


def test_karnopp_plant_keeps_the_l1_and_tight_bounds_rigorous():
    """A steady turn with the largest I_yy - I_zz the triangle inequality allows (= I_xx, a
    deck with a large roll inertia): the tight bound is attained to 3 % in the steady lean
    and Karnopp's term adds a few per cent to it, so a U without the term is violated; with
    the term in C (and so in U and W) every rigorous bound holds."""
    import yaml

    from escooter_cli import scenario_from_dict, simulate
    from escooter_cli import bounds as bnd
    from escooter_cli.simulation import bound_inputs

    from .conftest import study_dict

    data = study_dict("steady_circle")
    data.pop("uncertainty", None)
    data["controllers"] = [{"name": "PD", "law": "pd", "kp": 220.0, "kd": 60.0}]   # PD: C~ = C
    data["scooter"]["roll_inertia"] = 3.0
    data["inputs"]["path"]["radius"] = 5.0
    data["inputs"]["speed"]["cruise_speed"] = 6.0            # v^2 / R = 7.2 m/s^2, psi' = 1.2 rad/s
    runs = {}
    for plant in ({"type": "paper"}, {"type": "karnopp", "pitch_inertia": 3.5, "yaw_inertia": 0.5}):
        data["plant"] = plant
        runs[plant["type"]] = simulate(scenario_from_dict(yaml.safe_load(yaml.safe_dump(data))))
    b = runs["karnopp"].bounds
    rig = b[b["family"].isin(["l1", "tight"])]
    assert (rig["verdict"] == "held").all() and rig["guarantee"].all()
    tight = b[(b["family"] == "tight") & (b["quantity"] == "theta") & (b["supremum"] == "a_posteriori")]
    assert float(tight["ratio"].iloc[0]) > 0.95
    # the karnopp run's peak against the tight bound of the paper plant's disturbance: violated
    k, p = runs["karnopp"], runs["paper"]
    bi = bound_inputs(k.prepared.params, k.batch.summary)
    bp = bound_inputs(p.prepared.params, p.batch.summary)
    bi.u_post, bi.w_post = bp.u_post, bp.w_post
    assert bnd.evaluate(bi)[("theta", "tight", "a_posteriori")]["violated"][0]
