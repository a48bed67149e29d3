"""The Whipple-Carvallo plant against independent references.

The reference values are published in Meijaard, J. P., Papadopoulos, J. M., Ruina, A. and
Schwab, A. L. (2007), "Linearized dynamics equations for the balance and steer of a
bicycle: a benchmark and review", Proc. R. Soc. A 463, 1955-1982: the coefficient matrices
of section 5.3 (eq. 5.3 ff.), the eigenvalues of Table 2 and the weave and capsize speeds.
The collapse tests compare with the paper's one-body model of :mod:`escooter_cli.model`
(Lin, Jafari and Liu 2024, corrected sign) and with Karnopp's term.
"""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from escooter_cli import model
from escooter_cli.plants import stability, whipple
from escooter_cli.plants.params import Body, Inertia, WhipplePlant, Wheel, parameter_vector

# Meijaard et al. 2007, section 5.3: the benchmark bicycle's coefficient matrices
BENCH_M = [[80.81722, 2.31941332208709], [2.31941332208709, 0.29784188199686]]
BENCH_C1 = [[0.0, 33.86641391492494], [-0.85035641456978, 1.68540397397560]]
BENCH_K0 = [[-80.95, -2.59951685249872], [-2.59951685249872, -0.80329488458618]]
BENCH_K2 = [[0.0, 76.59734589573222], [0.0, 2.65431523794604]]
# Table 2: eigenvalues at v = 0, 1, ..., 10 m/s (real part, imaginary part)
BENCH_EIGS = {
    0: [(-5.53094371765393, 0), (-3.13164324790656, 0), (3.13164324790656, 0), (5.53094371765393, 0)],
    1: [(-7.11008014637442, 0), (-3.13423125066578, 0), (3.52696170990070, 0.80774027519930),
        (3.52696170990070, -0.80774027519930)],
    2: [(-8.67387984831735, 0), (-3.07158645641514, 0), (2.68234517512745, 1.68066296590675),
        (2.68234517512745, -1.68066296590675)],
    3: [(-10.35101467245920, 0), (-2.63366137253667, 0), (1.70675605663975, 2.31582447384325),
        (1.70675605663975, -2.31582447384325)],
    4: [(-12.15861426576450, 0), (-1.42944427361326, 0), (0.41325331521125, 3.07910818603206),
        (0.41325331521125, -3.07910818603206)],
    5: [(-14.07838969279820, 0), (-0.32286642900409, 0), (-0.77534188219585, 4.46486771378823),
        (-0.77534188219585, -4.46486771378823)],
    6: [(-16.08537123098030, 0), (-0.00406690076970, 0), (-1.52644486584142, 5.87673060598709),
        (-1.52644486584142, -5.87673060598709)],
    7: [(-18.15788466125262, 0), (0.10268170574766, 0), (-2.13875644258362, 7.19525913329805),
        (-2.13875644258362, -7.19525913329805)],
    8: [(-20.27940894394569, 0), (0.14327879765713, 0), (-2.69348683581097, 8.46037971396931),
        (-2.69348683581097, -8.46037971396931)],
    9: [(-22.43788559040858, 0), (0.15790184030917, 0), (-3.21675402252485, 9.69377351531791),
        (-3.21675402252485, -9.69377351531791)],
    10: [(-24.62459635017404, 0), (0.16105338653172, 0), (-3.72016840437287, 10.90681139476287),
         (-3.72016840437287, -10.90681139476287)],
}
WEAVE_SPEED, CAPSIZE_SPEED = 4.29238253634111, 6.02426201538837


@pytest.fixture(scope="module")
def bench():
    return parameter_vector(WhipplePlant(type="whipple"), 9.81)


def _sort(z):
    z = np.asarray(z, complex)
    return z[np.lexsort((z.imag, z.real))]


# ----------------------------------------------------------------------------- the benchmark


def test_linearisation_gives_the_benchmark_matrices(bench):
    M, C1, K0, K2 = whipple.linear_matrices(bench)
    for got, want in ((M, BENCH_M), (C1, BENCH_C1), (K0, BENCH_K0), (K2, BENCH_K2)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


@pytest.mark.parametrize("v", sorted(BENCH_EIGS))
def test_free_steer_eigenvalues_match_table_2(bench, v):
    got = stability.eigenvalues(bench, [float(v)])[0]
    want = _sort([complex(a, b) for a, b in BENCH_EIGS[v]])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)


def test_weave_and_capsize_speeds(bench):
    st = stability.analyse(bench, np.linspace(0.0, 10.0, 101))
    assert st.weave_speed == pytest.approx(4.292382, abs=1e-6)
    assert st.capsize_speed == pytest.approx(6.024262, abs=1e-6)
    assert st.weave_speed == pytest.approx(WEAVE_SPEED, abs=1e-9)
    assert st.capsize_speed == pytest.approx(CAPSIZE_SPEED, abs=1e-9)
    inside = (st.speeds > st.weave_speed) & (st.speeds < st.capsize_speed)
    assert (st.stable == inside).all()


def test_mode_names_follow_the_benchmark(bench):
    """At 5 m/s: weave pair, capsize -0.3229, caster -14.08 (Table 2); names carried down to v = 0."""
    st = stability.analyse(bench, np.linspace(0.0, 10.0, 101))
    i5 = int(np.argmin(abs(st.speeds - 5.0)))
    by_name = {n: st.eigenvalues[i5][st.names[i5] == n] for n in stability.MODES}
    assert len(by_name["weave"]) == 2 and abs(by_name["weave"][0].imag) == pytest.approx(4.46486771378823)
    assert by_name["capsize"][0].real == pytest.approx(-0.32286642900409, abs=1e-10)
    assert by_name["caster"][0].real == pytest.approx(-14.07838969279820, abs=1e-10)
    # at v = 0 the two positive real eigenvalues merge into the weave pair, the caster is the most negative
    assert set(st.names[0][st.eigenvalues[0].real > 0]) == {"weave"}
    assert st.names[0][0] == "caster" and st.names[0][1] == "capsize"
    assert all(n in stability.MODES for n in st.names.reshape(-1))


# ----------------------------------------------------------------------------- nonlinear against linear


def _project_matrices(p, v):
    M, C1, K0, K2 = (whipple.to_project_signs(x) for x in whipple.linear_matrices(p))
    return M, v * C1, float(p[whipple.P["g"]]) * K0 + v * v * K2


@pytest.mark.parametrize("v", [0.5, 3.0, 5.0, 8.0])
def test_prescribed_steer_roll_equation_is_the_first_benchmark_row(bench, v):
    """Small motions of the nonlinear roll equation (central differences) follow row 1 of
    M q'' + v C1 q' + (g K0 + v^2 K2) q = f, with the delta'' and v delta' coupling terms,
    and the steer torque needed follows row 2. Matrices from the paper, signs converted."""
    S = np.diag([1.0, -1.0])
    M, C, K = (S @ np.asarray(x) @ S for x in (BENCH_M, v * np.asarray(BENCH_C1),
                                                  9.81 * np.asarray(BENCH_K0) + v * v * np.asarray(BENCH_K2)))
    rng = np.random.default_rng(int(v * 10))
    for _ in range(5):
        th, thd, d, dd, ddd, tau = rng.normal(size=6)
        eps = 1e-5

        def at(s):
            return whipple.roll_dynamics(s * th, s * thd, s * d, s * dd, s * ddd, v, 0.0, s * tau, 0.0, bench)

        hi, lo = at(eps), at(-eps)
        thdd = (hi[0] - lo[0]) / (2 * eps)
        torque = (hi[1] - lo[1]) / (2 * eps)
        q, qd = np.array([th, d]), np.array([thd, dd])
        want = (tau - M[0, 1] * ddd - C[0] @ qd - K[0] @ q) / M[0, 0]
        assert thdd == pytest.approx(want, rel=1e-7, abs=1e-8)
        want_t = M[1, 0] * thdd + M[1, 1] * ddd + C[1] @ qd + K[1] @ q
        assert torque == pytest.approx(want_t, rel=1e-7, abs=1e-8)


def test_free_steer_nonlinear_equations_linearise_to_the_benchmark(bench):
    v = 4.0
    M, C, K = _project_matrices(bench, v)
    rng = np.random.default_rng(5)
    for _ in range(5):
        th, thd, d, dd, tau, ts = rng.normal(size=6)
        eps = 1e-5
        hi = whipple.free_steer_dynamics(eps * th, eps * thd, eps * d, eps * dd, v, eps * tau, eps * ts, 0.0, bench)
        lo = whipple.free_steer_dynamics(-eps * th, -eps * thd, -eps * d, -eps * dd, v, -eps * tau, -eps * ts, 0.0,
                                         bench)
        acc = (np.array(hi[:2]) - np.array(lo[:2])) / (2 * eps)
        want = np.linalg.solve(M, np.array([tau, ts]) - C @ [thd, dd] - K @ [th, d])
        np.testing.assert_allclose(acc, want, rtol=1e-7, atol=1e-8)


def test_pitch_solve_against_bisection(bench):
    """From straight ahead, the fixed Newton steps find the root that Brent's method brackets."""
    from scipy.optimize import brentq

    from escooter_cli.plants import whipple_generated as gen

    rng = np.random.default_rng(8)
    for _ in range(200):
        phi, de = rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8)
        args = (math.sin(phi), math.cos(phi), math.sin(de), math.cos(de))

        def f(th):
            return gen.pitch_residual(args[0], args[1], math.sin(th), math.cos(th), args[2], args[3], bench)[0]

        root = brentq(f, -0.3, 0.3, xtol=1e-15)
        th, s, c = whipple.solve_pitch(*args, 0.0, bench)
        assert th == pytest.approx(root, abs=1e-13) and abs(f(th)) < 1e-14
        assert s == pytest.approx(math.sin(th), abs=1e-15) and c == pytest.approx(math.cos(th), abs=1e-15)
    # from a guess near the overturned branch (front wheel on the ground at a pitch of 3.04 rad):
    # nan, not that configuration
    assert math.isnan(whipple.solve_pitch(0.0, 1.0, 0.0, 1.0, 3.0, bench)[0])


# ----------------------------------------------------------------------------- signs


def test_sign_conventions_of_the_project(bench):
    """theta > 0 leans right, delta > 0 steers left, psi counter-clockwise (README)."""
    # a left handlebar turns left: counter-clockwise yaw
    _, _, psid, _ = whipple.roll_dynamics(0.0, 0.0, 0.05, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, bench)
    assert psid > 0
    # steering left while upright throws the scooter to the right (C > 0 for a left turn)
    thdd, _, _, _ = whipple.roll_dynamics(0.0, 0.0, 0.05, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, bench)
    assert thdd > 0
    # gravity: leaning right falls further right; a positive roll torque rolls right
    assert whipple.roll_dynamics(0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, bench)[0] > 0
    a0 = whipple.roll_dynamics(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, bench)[0]
    assert a0 == 0.0 and whipple.roll_dynamics(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, bench)[0] > 0
    # mirror symmetry: the mirrored motion has the mirrored roll, steer torque and yaw rate
    x = (0.2, -0.3, 0.1, 0.4, -0.5, 4.0, 0.7, 3.0)
    a = whipple.roll_dynamics(*x, 0.0, bench)
    b = whipple.roll_dynamics(-x[0], -x[1], -x[2], -x[3], -x[4], x[5], x[6], -x[7], 0.0, bench)
    np.testing.assert_allclose([b[0], b[1], b[2], b[3]], [-a[0], -a[1], -a[2], a[3]], rtol=1e-12, atol=1e-14)
    # leaning right, the benchmark bicycle steers right by itself at low speed (K0 coupling)
    acc = whipple.free_steer_dynamics(0.05, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, bench)
    assert acc[1] < 0
    # the matrix conversion is an involution that flips the roll-steer coupling only
    M = np.array(BENCH_M)
    np.testing.assert_array_equal(whipple.to_project_signs(whipple.to_project_signs(M)), M)
    assert whipple.to_project_signs(M)[0, 1] == -M[0, 1] and whipple.to_project_signs(M)[0, 0] == M[0, 0]


# ----------------------------------------------------------------------------- collapse to one body


def _one_body_plant(m=14.0, h=0.34, r=0.63, I_th=0.54, w=0.84, I_yy=1.1, I_zz=1.1):
    """Zero trail, vertical steer axis, massless front assembly and wheels, point contacts."""
    nothing = Body(mass=0.0, com_x=0.5, com_z=0.0)
    point = Wheel(radius=0.0, mass=0.0, inertia_xx=0.0, inertia_yy=0.0)
    return WhipplePlant(type="whipple", wheelbase=w, trail=0.0, steer_axis_tilt_deg=0.0, rear_wheel=point,
                        front_wheel=point, front_assembly=nothing,
                        rear_frame=Body(mass=m, com_x=r, com_z=-h, inertia=Inertia(xx=I_th, yy=I_yy, zz=I_zz)))


def test_collapse_linear_is_the_papers_linearised_roll_equation():
    """M theta'' = tau + (m h r v / w) delta' + (m h v^2 / w) delta + m g h theta, from model.py."""
    m, h, r, I_th, w, g = 14.0, 0.34, 0.63, 0.54, 0.84, 9.81
    p = parameter_vector(_one_body_plant(I_yy=1.0, I_zz=0.6), g)   # I_yy != I_zz: third order only
    for v in (0.0, 1.5, 5.0):
        M, C, K = _project_matrices(p, v)
        Mb = model.total_roll_inertia(I_th, m, h)
        G = model.gravity_torque(m, h, g)
        # C's coefficients of delta and delta' at theta = 0: psi_dot = v delta / w, psi_ddot = v delta' / w
        c_delta = model.centrifugal_torque(m, h, r, v / w, 0.0, v, 0.0, model.CORRECTED)
        c_rate = model.centrifugal_torque(m, h, r, 0.0, v / w, v, 0.0, model.CORRECTED)
        np.testing.assert_allclose(M[0], [Mb, 0.0], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(C[0], [0.0, -c_rate], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(K[0], [-G, -c_delta], rtol=1e-13, atol=1e-13)


def _ground_to_handlebar(dg, dgd, th, thd):
    """Handlebar angle about a steer axis fixed in the rolled frame for a ground-plane angle
    dg: tan(delta) = tan(dg) cos(theta), and its rate."""
    t = np.tan(dg) * np.cos(th)
    rate = ((1 + np.tan(dg) ** 2) * dgd * np.cos(th) - np.tan(dg) * np.sin(th) * thd) / (1 + t * t)
    return np.arctan(t), rate


@pytest.mark.parametrize("I_yy, I_zz", [(1.1, 1.1), (1.0, 0.6)])
def test_collapse_nonlinear_is_the_papers_corrected_equation(I_yy, I_zz):
    """On the paper's inputs (lemniscate, sinusoidal speed), with the steering given in the
    ground plane: the multibody roll equation is M theta'' = tau + C cos + G sin (I_yy = I_zz),
    plus Karnopp's (I_yy - I_zz) psi'^2 sin cos otherwise; the yaw rate is v tan(delta) / w."""
    from escooter_cli import load_scenario
    from escooter_cli.inputs import Planner

    from .conftest import STUDIES

    sc = load_scenario(STUDIES / "paper.yaml")
    s = sc.scooter
    p = parameter_vector(_one_body_plant(s.mass, s.com_height, s.com_distance, s.roll_inertia, s.wheelbase,
                                         I_yy, I_zz), sc.gravity)
    planner = Planner(sc.inputs)
    t = np.linspace(0.0, sc.duration, 601)
    sig = planner.signals(t)
    dg, dgd = sig.steering(planner.alpha(s.wheelbase))
    th = 0.6 * np.sin(0.9 * t + 0.3)        # any roll motion: the equations are compared pointwise
    thd = 0.54 * np.cos(0.9 * t + 0.3)
    tau = 20.0 * np.cos(1.3 * t)
    M = model.total_roll_inertia(s.roll_inertia, s.mass, s.com_height)
    G = model.gravity_torque(s.mass, s.com_height, sc.gravity)
    worst = 0.0
    for k in range(len(t)):
        tan_d = np.tan(dg[k])
        curv = model.kinematic_curvature(tan_d, s.wheelbase)
        curv_rate = model.kinematic_curvature(model.tan_rate(dgd[k], tan_d), s.wheelbase)
        psid, psidd = model.yaw_rates(sig.v[k], sig.v_dot[k], curv, curv_rate)
        C = model.centrifugal_torque(s.mass, s.com_height, s.com_distance, psid, psidd, sig.v[k], np.sin(th[k]),
                                     model.CORRECTED)
        extra = model.karnopp_torque(I_yy, I_zz, psid, np.sin(th[k]), np.cos(th[k]))
        want = model.roll_acceleration(np.cos(th[k]), np.sin(th[k]), tau[k] + extra, M, C, G)
        dh, dhd = _ground_to_handlebar(dg[k], dgd[k], th[k], thd[k])
        for ddd in (0.0, 3.0):   # a massless front assembly: the handlebar's acceleration does not enter
            got, torque, psid_w, pitch = whipple.roll_dynamics(th[k], thd[k], dh, dhd, ddd, sig.v[k], sig.v_dot[k],
                                                               tau[k], 0.0, p)
            assert pitch == 0.0 and torque == pytest.approx(0.0, abs=1e-12)
            assert psid_w == pytest.approx(psid, rel=1e-12, abs=1e-14)
            worst = max(worst, abs(got - want) / (1.0 + abs(want)))
    assert worst < 1e-12


# ----------------------------------------------------------------------------- parameters


def _bench_dict(**changes):
    d = WhipplePlant(type="whipple").model_dump()
    for key, value in changes.items():
        node = d
        *path, last = key.split(".")
        for part in path:
            node = node[part]
        node[last] = value
    return d


@pytest.mark.parametrize("key, value, words", [
    ("rear_frame.inertia.xz", 9.0, "not positive semi-definite"),
    ("rear_frame.inertia.yy", 30.0, "triangle inequality"),
    ("front_wheel.inertia_yy", 0.5, "triangle inequality"),
    ("front_assembly.mass", 0.0, "massless body has no inertia"),
    ("rear_wheel.radius", 0.0, "cannot spin"),
    ("rear_frame.com_z", 0.9, "less than or equal to 0"),
    ("steer_axis_tilt_deg", 95.0, "less than 90"),
    ("wheelbase", 0.0, "greater than 0"),
])
def test_bad_parameters_are_refused_naming_the_field(key, value, words):
    from escooter_cli import ScenarioError, scenario_from_dict

    from .conftest import study_dict

    data = study_dict("benchmark_bicycle")
    data["plant"] = _bench_dict(**{key: value})
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    lines = err.value.lines()
    assert len(lines) == 1, lines
    field = "plant." + key.rsplit(".", 1)[0] if "inertia" in key and "wheel" not in key else "plant"
    assert lines[0].startswith(field) and words in lines[0], lines[0]


def test_a_geometry_without_front_contact_is_refused():
    """A steer axis meeting the ground 3 m behind the front wheel: steering swings the wheel
    around it, and no pitch of the rear frame puts it back on the ground."""
    with pytest.raises(ValueError, match="no front-contact solution at a handlebar angle of 46 deg"):
        WhipplePlant(type="whipple", trail=-3.0, steer_axis_tilt_deg=30.0)
    WhipplePlant(type="whipple", trail=-0.5, steer_axis_tilt_deg=30.0)  # a reversed fork is fine


def test_parameter_vector_layout():
    p = parameter_vector(WhipplePlant(type="whipple"), 9.81)
    P = whipple.P
    assert p[P["w"]] == 1.02 and p[P["g"]] == 9.81 and p[P["slam"]] == pytest.approx(math.sin(math.pi / 10))
    assert p[P["kR"]] == pytest.approx(0.12 / 0.3**2) and p[P["kF"]] == pytest.approx(0.28 / 0.35**2)
    assert p[P["zB"]] == -0.9 and p[P["IBxz"]] == 2.4 and p[P["IHxz"]] == -0.00756


# ----------------------------------------------------------------------------- generated code


@pytest.mark.slow
def test_generated_module_is_what_the_derivation_gives(tmp_path):
    """Derive the equations again (under a minute) and compare the checked-in module numerically."""
    from escooter_cli.plants import derive_whipple, whipple_generated

    path = tmp_path / "regenerated.py"
    path.write_text(derive_whipple.generate(derive_whipple.derive()), encoding="utf-8")
    spec = importlib.util.spec_from_file_location("regenerated", path)
    fresh = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fresh)
    assert fresh.PARAMETERS == whipple_generated.PARAMETERS
    rng = np.random.default_rng(2)
    p0 = parameter_vector(WhipplePlant(type="whipple"), 9.81)
    for _ in range(20):
        p = p0 * rng.uniform(0.5, 1.5, p0.size)
        ang = rng.uniform(-1.0, 1.0, 3)
        trig = [f(a) for a in ang for f in (math.sin, math.cos)]
        u = list(rng.normal(size=5))
        for name, args in (("pitch_residual", trig), ("constraint_terms", trig), ("dynamics_terms", trig + u)):
            np.testing.assert_allclose(getattr(fresh, name)(*args, p), getattr(whipple_generated, name)(*args, p),
                                       rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fresh.linear_matrices(p), whipple_generated.linear_matrices(p), rtol=1e-12,
                                   atol=1e-12)


@pytest.mark.slow
def test_the_plant_compiles_with_numba_to_the_same_numbers(bench):
    import numba

    fast = whipple.build(numba.njit(nogil=True, cache=False))
    x = (0.2, -0.3, 0.1, 0.4, -0.5, 4.0, 0.7, 3.0, 0.0)
    np.testing.assert_allclose(fast.roll_dynamics(*x, bench), whipple.roll_dynamics(*x, bench), rtol=1e-13)
