"""Derive the Whipple-Carvallo bicycle equations with sympy and write them as plain functions.

Run ``python -m escooter_cli.plants.derive_whipple`` to regenerate
``escooter_cli/plants/whipple_generated.py`` (under a minute); the slow test
``tests/test_whipple.py::test_generated_module_is_what_the_derivation_gives`` derives the
equations again and compares the two numerically. Nothing here runs at simulation time.

Model (Meijaard, Papadopoulos, Ruina and Schwab 2007, "Linearized dynamics equations for the
balance and steer of a bicycle: a benchmark and review", Proc. R. Soc. A 463): four rigid
bodies (rear frame B with the rider, front assembly H, knife-edge wheels R and F), ideal
rolling without slip on flat ground. Axes and signs are the benchmark's: x forward, y to the
right, z down; roll phi about the heading (positive leans right), steer delta about the
steer axis pointing down (positive steers right), yaw psi about the downward vertical.

Kane's method, with the constraints kept in numerical form:

* generalised speeds u = (psi', phi', theta', delta', v), theta the pitch of the rear frame
  and v the forward speed of the rear contact point (which embeds the rear wheel's rolling
  constraints: its contact moves along the heading, and the wheel spins at -v / r_R about
  its axle relative to the rolled frame);
* the holonomic front-contact constraint f(phi, theta, delta) = 0 (the front wheel touches
  the ground) gives the pitch, solved at each evaluation by Newton's method, and its rate
  theta' = -(f_phi phi' + f_delta delta') / f_theta;
* the front wheel's lateral rolling constraint L . u = 0 gives the yaw rate; the front
  wheel's longitudinal one gives its spin (embedded in its angular velocity);
* E_k = -(F*_k + F_gravity,k) for each of the five speeds, linear in the accelerations:
  E = Mhat(q) a + N(q, u). With the dependent speeds u_d = B u_i (u_i = phi', delta', v)
  the constrained equations are  B~^T E = generalised applied forces (roll torque, steer
  torque, drive force), B~ the 5 x 3 matrix of partial speeds.

A wheel's spin inertia I_yy enters only as k = I_yy / r^2 (its spin is W / r with W a
velocity), so the generated functions stay finite for point contacts (r = 0, k = 0).

The module written is plain arithmetic on floats (math.sqrt only), compilable by numba:

* ``pitch_residual(sphi, cphi, sth, cth, sdel, cdel, p)`` -> f [m], df/dtheta [m];
* ``constraint_terms(sphi, cphi, sth, cth, sdel, cdel, p)`` -> the first and second partial
  derivatives of f and the coefficients of L with their partial derivatives;
* ``dynamics_terms(sphi, cphi, sth, cth, sdel, cdel, u_psi, u_phi, u_th, u_del, v, p)`` ->
  the rows psi, phi, th, del of the symmetric Mhat from the diagonal on (14 entries) and
  N_psi, N_phi, N_th, N_del (the v row, the drive force, is not needed with v prescribed);
* ``linear_matrices(p)`` -> M, C1, K0, K2 of the linearisation about upright straight
  running (the benchmark's form M q'' + v C1 q' + (g K0 + v^2 K2) q = f).

``p`` is the parameter vector in the order of ``PARAMETERS`` below.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import sympy as sp
import sympy.physics.mechanics as me
from sympy.printing.pycode import PythonCodePrinter

#: Order of the parameter vector p of the generated functions (benchmark symbols, SI).
#: slam, clam: sine and cosine of the steer-axis tilt; kR, kF: I_yy / r^2 of the wheels [kg].
PARAMETERS = ("w", "c", "slam", "clam", "g", "rR", "rF",
              "mR", "IRxx", "kR",
              "mB", "xB", "zB", "IBxx", "IByy", "IBzz", "IBxz",
              "mH", "xH", "zH", "IHxx", "IHyy", "IHzz", "IHxz",
              "mF", "IFxx", "kF")

SPEEDS = ("u_psi", "u_phi", "u_th", "u_del", "v")
ANGLES = ("phi", "th", "delta")

OUT = Path(__file__).with_name("whipple_generated.py")


def derive():
    """The symbolic pieces: dict of name -> sympy expression (or list of them).

    Returns
    -------
    dict with keys f, f1 (3 partials by phi, th, delta), f2 (6 second partials: phiphi,
    phith, phidel, thth, thdel, deldel), L (5 coefficients of u), dL (5 x 3 partials of the
    coefficients by the angles), Mhat (5 x 5), N (5), linear (M, C1, K0, K2 as 2 x 2), and
    the symbols used.
    """
    t = me.dynamicsymbols._t
    P = {name: sp.Symbol(name, real=True) for name in PARAMETERS}
    w, c, slam, clam, g, rR, rF = (P[k] for k in ("w", "c", "slam", "clam", "g", "rR", "rF"))
    lam = sp.Symbol("lam", real=True)

    psi, phi, th, de, v = me.dynamicsymbols("psi phi th delta v")
    N = me.ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [psi, N.z])        # yaw: heading frame, z down
    Ar = A.orientnew("Ar", "Axis", [phi, A.x])      # roll about the heading
    B = Ar.orientnew("B", "Axis", [th, Ar.y])       # pitch of the rear frame about the rear axle
    E = B.orientnew("E", "Axis", [lam, B.y])        # E.z is the steer axis, pointing down
    Hs = E.orientnew("Hs", "Axis", [de, E.z])       # steer
    H = Hs.orientnew("H", "Axis", [-lam, Hs.y])     # front frame: equal to B at delta = 0

    # points, from the rear contact CR, which moves at v along the heading
    CR = me.Point("CR")
    CR.set_vel(N, v * A.x)
    PR = CR.locatenew("PR", -rR * Ar.z)                                    # rear wheel centre
    Bo = PR.locatenew("Bo", P["xB"] * B.x + (P["zB"] + rR) * B.z)          # rear frame COM
    Q = PR.locatenew("Q", (w + c) * B.x + rR * B.z)                        # steer axis at the ground
    PF = Q.locatenew("PF", -c * H.x - rF * H.z)                            # front wheel centre
    Ho = Q.locatenew("Ho", (P["xH"] - w - c) * H.x + P["zH"] * H.z)        # front assembly COM

    qd = {psi.diff(t): sp.Symbol("u_psi"), phi.diff(t): sp.Symbol("u_phi"),
          th.diff(t): sp.Symbol("u_th"), de.diff(t): sp.Symbol("u_del")}
    qdd = {psi.diff(t, 2): sp.Symbol("a_psi"), phi.diff(t, 2): sp.Symbol("a_phi"),
           th.diff(t, 2): sp.Symbol("a_th"), de.diff(t, 2): sp.Symbol("a_del"), v.diff(t): sp.Symbol("vd")}
    U = [sp.Symbol(s) for s in SPEEDS[:4]] + [sp.Symbol("v")]
    ACC = [sp.Symbol(s) for s in ("a_psi", "a_phi", "a_th", "a_del", "vd")]
    plain = {psi: sp.Symbol("psi"), phi: sp.Symbol("phi"), th: sp.Symbol("th"), de: sp.Symbol("delta"),
             v: sp.Symbol("v")}

    structural = {**qdd, **qd, **plain}

    def to_plain(expr):
        """Time derivatives to speed and acceleration symbols, coordinates to plain symbols.

        A structural replacement (xreplace), top down, so that a derivative is replaced whole
        before its coordinate; ten times faster than subs on the equations of motion, and
        checked: nothing of time is left."""
        out = sp.sympify(expr).xreplace(structural)
        assert t not in out.free_symbols, "a time derivative was left unreplaced"
        return out

    def vel(point):
        return v * A.x + point.pos_from(CR).dt(N)

    # wheel spins: total axial rates W / r, W from the longitudinal rolling constraints
    zN = A.z  # the downward vertical (A is N yawed about it), so that psi drops out
    hy_z = H.y.dot(zN)
    root = sp.sqrt(1 - hy_z**2)
    fhat_F = H.y.cross(zN) / root                              # front wheel's forward direction
    W_R = -vel(PR).dot(A.x)
    W_F = -vel(PF).dot(fhat_F)

    # holonomic constraint: the front contact is on the ground (z = 0)
    f = PF.pos_from(CR).dot(zN) + rF * root
    # lateral rolling constraint of the front wheel: contact velocity along the axle is zero
    Lexpr = vel(PF).dot(H.y) - rF * H.ang_vel_in(N).dot(fhat_F)

    speeds_t = [psi.diff(t), phi.diff(t), th.diff(t), de.diff(t), v]

    def partials(vec_expr, frame):
        """Partial velocities (vectors) of a velocity-like vector with respect to the five speeds."""
        return [vec_expr.diff(s, frame) if s is not v else vec_expr.diff(v, frame) for s in speeds_t]

    bodies = []  # (mass, COM point, frame, inertia dyadic) for the rigid bodies B and H
    I_B = me.inertia(B, P["IBxx"], P["IByy"], P["IBzz"], 0, 0, P["IBxz"])
    I_H = me.inertia(H, P["IHxx"], P["IHyy"], P["IHzz"], 0, 0, P["IHxz"])
    bodies.append((P["mB"], Bo, B, I_B))
    bodies.append((P["mH"], Ho, H, I_H))

    Ek = [sp.S.Zero] * 5
    # translation of every mass (wheel centres are their COMs) and gravity (along +z)
    for m, pt in ((P["mB"], Bo), (P["mH"], Ho), (P["mR"], PR), (P["mF"], PF)):
        vp = vel(pt).express(Ar)  # components in the rolled frame: a quarter fewer operations
        ap = vp.dt(N)
        pv = partials(vp, N)
        for k in range(5):
            Ek[k] += m * ap.dot(pv[k]) - m * g * zN.dot(pv[k])
    # rotation of the rigid bodies: (I . alpha + omega x I . omega) . partial omega
    for m, pt, frame, inert in bodies:
        om = frame.ang_vel_in(N)
        al = om.dt(N)
        pw = partials(om, N)
        torque = inert.dot(al) + om.cross(inert.dot(om))
        for k in range(5):
            Ek[k] += torque.dot(pw[k])
    # rotation of the wheels, axisymmetric about their axles y (see the module docstring):
    # I_xx d(om_p)/dt . d om_p/du_k + k W' dW/du_k + k r W (y' . d om_p/du_k),
    # om_p the carrier's angular velocity without its axial part, y' the axle's rate
    for carrier, axle, W, k_sym, Ixx, r in ((Ar, Ar.y, W_R, P["kR"], P["IRxx"], rR),
                                            (H, H.y, W_F, P["kF"], P["IFxx"], rF)):
        om_c = carrier.ang_vel_in(N)
        om_p = om_c - om_c.dot(axle) * axle
        dom_p = om_p.dt(N)
        pwp = partials(om_p, N)
        ydot = om_c.cross(axle)
        dW = sp.diff(W, t)
        for k in range(5):
            dW_du = sp.diff(W, speeds_t[k])
            Ek[k] += Ixx * dom_p.dot(pwp[k]) + k_sym * dW * dW_du + k_sym * r * W * ydot.dot(pwp[k])

    sub_lam = {sp.sin(lam): slam, sp.cos(lam): clam}

    def fin(expr):
        out = to_plain(expr).xreplace(sub_lam)
        assert lam not in out.free_symbols, "the steer-axis tilt left outside its sine and cosine"
        return out

    Ek = [fin(e) for e in Ek]
    Mhat = [[sp.diff(Ek[k], ACC[j]) for j in range(5)] for k in range(5)]
    zero_acc = {a: 0 for a in ACC}
    Nvec = [Ek[k].xreplace(zero_acc) for k in range(5)]

    angles = [sp.Symbol(s) for s in ANGLES]
    f_p = fin(f)
    f1 = [sp.diff(f_p, a) for a in angles]
    f2 = [sp.diff(f1[i], angles[j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))]
    L_p = fin(Lexpr)
    Lc = [sp.diff(L_p, u) for u in U]
    dL = [[sp.diff(Lc[k], a) for a in angles] for k in range(5)]
    assert all(sp.diff(x, sp.Symbol("psi")) == 0 for x in [f_p, L_p] + Nvec), "psi must drop out"

    linear = linearise(Mhat, Nvec, f1, f2, Lc, dL, P)
    return {"f": f_p, "f1": f1, "f2": f2, "L": Lc, "dL": dL, "Mhat": Mhat, "N": Nvec, "linear": linear,
            "P": P}


def linearise(Mhat, Nvec, f1, f2, Lc, dL, P):
    """M, C1, K0, K2 of the constrained roll and steer equations about upright straight running.

    The chain rule applied to the pieces at the upright point x0 (angles, rates and
    accelerations zero, speed v): the constrained equation r is E~_r = sum_k w_rk E_k with
    E = Mhat a + N and w_phi = (B_psiphi, 1, B_thphi, 0, 0), w_del = (B_psidel, 0, B_thdel, 1, 0).
    The pitch, its rate and acceleration are of second order in the roll and steer angles
    (mirror symmetry: f_phi = f_del = 0 at x0), so they drop out of the first-order terms.
    Taking derivatives of the small pieces at x0, instead of differentiating the assembled
    equations, keeps this to seconds.
    """
    phi, th, de = sp.symbols("phi th delta")
    u_psi, u_phi, u_th, u_del, v = sp.symbols("u_psi u_phi u_th u_del v")
    at0 = {phi: 0, th: 0, de: 0}
    speeds0 = {u_psi: 0, u_phi: 0, u_th: 0, u_del: 0}

    def z(expr):
        return sp.simplify(sp.sympify(expr).xreplace(at0))

    fth0 = z(f1[1])
    assert z(f1[0]) == 0 and z(f1[2]) == 0, "the front contact height must be even in roll and steer"
    f_pp, f_pd, f_dd = z(f2[0]), z(f2[2]), z(f2[5])
    L0 = [z(x) for x in Lc]
    dL0 = [[z(x) for x in row] for row in dL]
    Lpsi, Lphi, Lth, Ldel, Lv = L0
    assert Lv == 0, "straight running must be a solution"
    # perturbation variables X = (phi, delta, u_phi, u_del, a_phi, a_del); derivatives as lists over X
    nX = 6
    unit = lambda i: [sp.S.One if j == i else sp.S.Zero for j in range(nX)]  # noqa: E731
    zero = [sp.S.Zero] * nX
    d_phi, d_del, d_uphi, d_udel, d_aphi, d_adel = (unit(i) for i in range(nX))
    dq = [d_phi, zero, d_del]                                     # (phi, th, delta): theta is O(2)
    # B_th = -f_(phi, del) / f_th: zero at x0, first-order through f's second partials
    dBthphi = [-(f_pp * d_phi[i] + f_pd * d_del[i]) / fth0 for i in range(nX)]
    dBthdel = [-(f_pd * d_phi[i] + f_dd * d_del[i]) / fth0 for i in range(nX)]
    dLk = [[dL0[k][0] * d_phi[i] + dL0[k][2] * d_del[i] for i in range(nX)] for k in range(5)]
    Bpsiphi0, Bpsidel0 = -Lphi / Lpsi, -Ldel / Lpsi
    dBpsiphi = [-(dLk[1][i] + Lth * dBthphi[i]) / Lpsi + Lphi * dLk[0][i] / Lpsi**2 for i in range(nX)]
    dBpsidel = [-(dLk[3][i] + Lth * dBthdel[i]) / Lpsi + Ldel * dLk[0][i] / Lpsi**2 for i in range(nX)]
    dBpsiv = [-dLk[4][i] / Lpsi for i in range(nX)]               # Lv0 = 0
    # speeds (u_psi, u_phi, u_th, u_del, v) and accelerations (a_psi, a_phi, a_th, a_del, vd)
    du = [[Bpsiphi0 * d_uphi[i] + Bpsidel0 * d_udel[i] + v * dBpsiv[i] for i in range(nX)],
          d_uphi, zero, d_udel, zero]
    da_psi = [-(Lphi * d_aphi[i] + Ldel * d_adel[i] + v * (dL0[4][0] * d_uphi[i] + dL0[4][2] * d_udel[i]))
              / Lpsi for i in range(nX)]
    da = [da_psi, d_aphi, zero, d_adel, zero]
    U = [u_psi, u_phi, u_th, u_del, v]
    angles = [phi, th, de]
    Mh0 = [[z(Mhat[k][j]) for j in range(5)] for k in range(5)]
    N0, dN = [], []
    for k in range(5):
        n_speed0 = sp.sympify(Nvec[k]).xreplace(speeds0)           # N at u = (0, 0, 0, 0, v)
        N0.append(sp.simplify(n_speed0.xreplace(at0)))
        dn_q = [sp.simplify(sp.diff(n_speed0.xreplace({a: 0 for a in angles if a is not q}), q).xreplace(at0))
                for q in angles]
        n_q0 = sp.sympify(Nvec[k]).xreplace(at0)
        dn_u = [sp.simplify(sp.diff(n_q0, s).xreplace(speeds0)) for s in U]
        dN.append([sum(dn_q[j] * dq[j][i] for j in range(3)) + sum(dn_u[s] * du[s][i] for s in range(5))
                   for i in range(nX)])
    dE = [[sum(Mh0[k][j] * da[j][i] for j in range(5)) + dN[k][i] for i in range(nX)] for k in range(5)]
    w0 = {"phi": [Bpsiphi0, 1, 0, 0, 0], "del": [Bpsidel0, 0, 0, 1, 0]}
    dw = {"phi": [dBpsiphi, zero, dBthphi, zero, zero], "del": [dBpsidel, zero, dBthdel, zero, zero]}
    rows = []
    for r in ("phi", "del"):
        rows.append([sp.simplify(sum(dw[r][k][i] * N0[k] + w0[r][k] * dE[k][i] for k in range(5)))
                     for i in range(nX)])
    g = P["g"]
    out = {"M": [[rows[i][4 + j] for j in range(2)] for i in range(2)]}
    C = [[rows[i][2 + j] for j in range(2)] for i in range(2)]
    K = [[rows[i][j] for j in range(2)] for i in range(2)]
    out["C1"] = [[sp.simplify(sp.diff(x, v)) for x in row] for row in C]
    out["K0"] = [[sp.simplify(sp.diff(x, g)) for x in row] for row in K]
    out["K2"] = [[sp.simplify(sp.diff(x, v, 2) / 2) for x in row] for row in K]
    for i in range(2):
        for j in range(2):
            assert sp.simplify(C[i][j] - v * out["C1"][i][j]) == 0
            assert sp.simplify(K[i][j] - g * out["K0"][i][j] - v**2 * out["K2"][i][j]) == 0
            assert v not in out["M"][i][j].free_symbols
    return out


# ----------------------------------------------------------------------------- code printing

TRIG = {"phi": ("sphi", "cphi"), "th": ("sth", "cth"), "delta": ("sdel", "cdel")}


def _trig_symbols(expr):
    rep = {}
    for name, (s, c) in TRIG.items():
        x = sp.Symbol(name)
        rep[sp.sin(x)] = sp.Symbol(s)
        rep[sp.cos(x)] = sp.Symbol(c)
    out = sp.sympify(expr).xreplace(rep)
    left = {str(a) for a in out.free_symbols} & set(TRIG)
    assert not left, f"angles left outside sin/cos: {left}"
    return out


class _Printer(PythonCodePrinter):
    """Plain arithmetic: x*x for squares, math.sqrt, floats for rationals."""

    def _print_Pow(self, expr, rational=False):
        b, e = expr.as_base_exp()
        if e == 2:
            return f"({self._print(b)})*({self._print(b)})" if not b.is_Atom else f"{self._print(b)}*{self._print(b)}"
        if e == -1:
            return f"1.0/({self._print(b)})"
        if e == sp.Rational(1, 2):
            return f"math.sqrt({self._print(b)})"
        if e == sp.Rational(-1, 2):
            return f"1.0/math.sqrt({self._print(b)})"
        if e.is_Integer and e > 0:
            return "*".join([f"({self._print(b)})"] * int(e))
        if e.is_Integer and e < 0:
            return "1.0/(" + "*".join([f"({self._print(b)})"] * int(-e)) + ")"
        return super()._print_Pow(expr, rational)

    def _print_Rational(self, expr):
        return repr(float(expr.p) / float(expr.q))

    def _print_Integer(self, expr):
        return f"{int(expr)}.0"


def _function(name, args, doc, exprs, params_used_from):
    """Source of one function: unpack p, CSE, return a flat tuple."""
    pr = _Printer({"fully_qualified_modules": True})
    exprs = [_trig_symbols(e) for e in exprs]
    reps, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("x"))
    used = {str(x) for e in exprs for x in e.free_symbols}
    lines = [f"def {name}({', '.join(args)}):", f'    """{doc}"""']
    for i, pname in enumerate(params_used_from):
        if pname in used:
            lines.append(f"    {pname} = p[{i}]")
    for sym, val in reps:
        lines.append(f"    {sym} = {pr.doprint(val)}")
    lines.append("    return (")
    for e in reduced:
        lines.append(f"        {pr.doprint(e)},")
    lines.append("    )")
    return "\n".join(lines) + "\n", len(reps)


def generate(pieces) -> str:
    trig = "sphi, cphi, sth, cth, sdel, cdel"
    parts = []
    fn, _ = _function("pitch_residual", trig.split(", ") + ["p"],
                      "Front contact height f [m] (zero on the ground) and df/dtheta [m].",
                      [pieces["f"], pieces["f1"][1]], PARAMETERS)
    parts.append(fn)
    cons = list(pieces["f1"]) + list(pieces["f2"]) + list(pieces["L"]) + [x for row in pieces["dL"] for x in row]
    fn, _ = _function("constraint_terms", trig.split(", ") + ["p"],
                      "f_phi, f_th, f_del; f_phiphi, f_phith, f_phidel, f_thth, f_thdel, f_deldel; "
                      "L_psi, L_phi, L_th, L_del, L_v; dL_k/d(phi, th, del) for k = psi, phi, th, del, v "
                      "(row by row).", cons, PARAMETERS)
    parts.append(fn)
    M = pieces["Mhat"]
    # rows psi, phi, th, del: the v row (the drive force) is not needed with v prescribed
    dyn = [M[i][j] for i in range(4) for j in range(i, 5)] + list(pieces["N"][:4])
    fn, _ = _function("dynamics_terms", trig.split(", ") + list(SPEEDS) + ["p"],
                      "Mhat rows psi, phi, th, del from the diagonal on (00, 01, .. 04, 11, .., 14, 22, .., 34: "
                      "14 entries), then N_psi, N_phi, N_th, N_del.",
                      dyn, PARAMETERS)
    parts.append(fn)
    lin = pieces["linear"]
    linx = [lin[k][i][j] for k in ("M", "C1", "K0", "K2") for i in range(2) for j in range(2)]
    fn, _ = _function("linear_matrices", ["p"],
                      "M, C1, K0, K2 (each row by row: 11, 12, 21, 22) about upright straight running.",
                      linx, PARAMETERS)
    parts.append(fn)
    header = (
        '"""Whipple-Carvallo bicycle equations, generated by escooter_cli.plants.derive_whipple.\n\n'
        "Do not edit: run ``python -m escooter_cli.plants.derive_whipple`` to regenerate.\n"
        "Benchmark axes and signs (x forward, y right, z down); see derive_whipple for the\n"
        "derivation and escooter_cli.plants.whipple for the functions built on these.\n"
        '"""\n\n'
        "# flake8: noqa\n"
        "import math\n\n"
        f"PARAMETERS = {PARAMETERS!r}\n\n\n"
    )
    return header + "\n\n".join(parts)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT, help="file to write")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    pieces = derive()
    t1 = time.perf_counter()
    text = generate(pieces)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(args.out)
    print(f"derived in {t1 - t0:.1f} s, printed in {time.perf_counter() - t1:.1f} s: wrote {args.out}")


if __name__ == "__main__":
    main()
