"""The clothoid track: straights and arcs joined by clothoids (Euler spirals).

Check values: curvature linear in arc length on the clothoids, positions from quadrature of
the heading (independent of the Fresnel closed form), the published values of the Fresnel
integrals, continuity at the joints, the planner's steering in closed form, and a
simulation on the track against the steady lean and the yaw acceleration in closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from escooter_cli import inputs as ip
from escooter_cli import scenario as sc
from escooter_cli.errors import ScenarioError
from escooter_cli.report.scenario_text import describe_path
from escooter_cli.scenario import load_scenario, scenario_from_dict
from escooter_cli.simulation import simulate

from .conftest import study_dict, study_path

DEG = np.pi / 180

#: left turn, straight, right turn with no arc (its clothoids make the whole turn), left turn
SEGMENTS = [
    {"length": 12.0},
    {"radius": 10.0, "angle_deg": 75.0, "transition": 4.0},
    {"length": 7.5},
    {"radius": 6.0, "angle_deg": -40.0, "transition": 6.0 * 40.0 * DEG},
    {"radius": 25.0, "angle_deg": 30.0, "transition": 9.0},
    {"length": 3.0},
]


def spec(segments=None, **extra):
    data = {"path": {"type": "clothoid_track", "segments": segments or SEGMENTS, **extra},
            "speed": {"type": "constant", "speed": 4.0}}
    return sc.Inputs.model_validate(data).path


def expected_pieces(segments):
    """(s_start, length, kappa_start, kappa_end) of every piece, from the segments alone."""
    out, s = [], 0.0
    for seg in segments:
        if "length" in seg:
            out.append((s, seg["length"], 0.0, 0.0))
            s += seg["length"]
            continue
        k = math.copysign(1.0 / seg["radius"], seg["angle_deg"])
        t = seg["transition"]
        arc = seg["radius"] * abs(seg["angle_deg"]) * DEG - t
        for length, k0, k1 in ((t, 0.0, k), (arc, k, k), (t, k, 0.0)):
            if length > 1e-9:
                out.append((s, length, k0, k1))
                s += length
    return out


def kappa_ref(s, pieces):
    """Piecewise-linear curvature written out from the segments (not the implementation's)."""
    for s0, length, k0, k1 in pieces:
        if s0 <= s < s0 + length:
            return k0 + (k1 - k0) * (s - s0) / length
    return pieces[-1][3]


def heading_ref(s, pieces, psi0):
    """psi(s) = psi0 + the integral of kappa_ref, by quadrature."""
    joints = [p[0] for p in pieces if 0 < p[0] < s]
    # exact: Gauss-Kronrod integrates each linear piece exactly (the joints are break points)
    return psi0 + quad(kappa_ref, 0.0, s, args=(pieces,), points=joints or None, limit=200, epsabs=1e-13,
                       epsrel=0.0)[0]


# ----------------------------------------------------------------------------- geometry


def test_curvature_is_linear_in_arc_length_on_the_clothoids():
    track = ip.make_path(spec())
    pieces = expected_pieces(SEGMENTS)
    assert len(pieces) == 1 + 3 + 1 + 2 + 3 + 1  # the no-arc turn has two clothoids only
    for s0, length, k0, k1 in pieces:
        u = np.linspace(0.0, length, 41)[1:-1]
        kappa, dkappa = track.curvature(s0 + u)
        assert kappa == pytest.approx(k0 + (k1 - k0) * u / length, rel=1e-13, abs=1e-15)
        assert dkappa == pytest.approx(np.full_like(u, (k1 - k0) / length), rel=1e-13, abs=1e-16)
        # linear: second differences vanish; the derivative is what central differences give
        assert np.max(np.abs(np.diff(kappa, 2))) < 1e-15
        h = 1e-4
        fd = (track.curvature(s0 + u + h)[0] - track.curvature(s0 + u - h)[0]) / (2 * h)
        assert fd == pytest.approx(dkappa, rel=1e-8, abs=1e-12)


def test_the_unit_clothoid_ends_at_the_published_fresnel_integrals():
    """kappa = pi s (c = pi) from heading 0: the point at s = 1 is (C(1), S(1)) of the
    pi/2-normalised Fresnel integrals, C(1) = 0.7798934004, S(1) = 0.4382591474
    (Abramowitz and Stegun, Table 7.7)."""
    track = ip.make_path(spec([{"radius": 1.0 / np.pi, "angle_deg": 180.0, "transition": 1.0}]))
    x, y = track.position(np.array([1.0]))
    assert x[0] == pytest.approx(0.7798934004, abs=1e-10)
    assert y[0] == pytest.approx(0.4382591474, abs=1e-10)
    # the turn's two clothoids meet there at the greatest curvature, 1 / R = pi, and the
    # turn (no arc: the clothoids turn by T / R = pi) ends at s = 2 heading back
    assert track.curvature(np.array([1.0]))[0][0] == pytest.approx(np.pi, rel=1e-15)
    assert track.heading(np.array([2.0]))[0] == pytest.approx(np.pi, rel=1e-15)


@pytest.mark.parametrize("heading_deg", [0.0, 30.0, -135.0])
def test_positions_are_the_quadrature_of_the_heading(heading_deg):
    """x(s) = int cos psi, y(s) = int sin psi with psi from the curvature by quadrature: the
    Fresnel closed form in the world frame, with the start heading applied."""
    track = ip.make_path(spec(heading_deg=heading_deg))
    pieces = expected_pieces(SEGMENTS)
    psi0 = heading_deg * DEG
    ends = [s0 + length for s0, length, _, _ in pieces]
    probes = sorted(set(ends + [s0 + 0.37 * length for s0, length, _, _ in pieces]))
    x, y = track.position(np.array(probes))
    psi = track.heading(np.array(probes))
    for i, s in enumerate(probes):
        joints = [p[0] for p in pieces if 0 < p[0] < s]
        opts = dict(points=joints or None, limit=200, epsabs=1e-12, epsrel=1e-12)
        xq = quad(lambda q: math.cos(heading_ref(q, pieces, psi0)), 0.0, s, **opts)[0]
        yq = quad(lambda q: math.sin(heading_ref(q, pieces, psi0)), 0.0, s, **opts)[0]
        assert (x[i], y[i]) == pytest.approx((xq, yq), abs=1e-9), s
        assert psi[i] == pytest.approx(heading_ref(s, pieces, psi0), abs=1e-12)


def test_arc_length_is_the_parameter_and_its_total_is_closed_form():
    track = ip.make_path(spec())
    turns = [s for s in SEGMENTS if "radius" in s]
    closed_form = sum(s["length"] for s in SEGMENTS if "length" in s) + sum(
        t["radius"] * abs(t["angle_deg"]) * DEG + t["transition"] for t in turns)
    assert track.total == pytest.approx(closed_form, rel=1e-15)
    assert track.length == track.total and not track.closed
    # |dr/ds| = 1 everywhere (central differences)
    s = np.linspace(1e-3, track.total - 1e-3, 2001)
    h = 1e-5
    xp, yp = track.position(s + h)
    xm, ym = track.position(s - h)
    assert np.hypot(xp - xm, yp - ym) / (2 * h) == pytest.approx(np.ones_like(s), abs=1e-9)
    # the heading is the direction of travel
    psi = track.heading(s)
    assert np.arctan2(yp - ym, xp - xm) == pytest.approx(np.angle(np.exp(1j * psi)), abs=1e-8)


def test_position_heading_and_curvature_are_continuous_at_every_joint():
    track = ip.make_path(spec(heading_deg=20.0))
    pieces = expected_pieces(SEGMENTS)
    eps = 1e-9
    for s0, _, _, _ in pieces[1:]:
        a, b = np.array([s0 - eps]), np.array([s0 + eps])
        (xa, ya), (xb, yb) = track.position(a), track.position(b)
        assert math.hypot(xb[0] - xa[0], yb[0] - ya[0]) == pytest.approx(2 * eps, rel=1e-4)
        assert abs(track.heading(b)[0] - track.heading(a)[0]) < 1e-9
        assert abs(track.curvature(b)[0][0] - track.curvature(a)[0][0]) < 1e-9
    # the curvature rate jumps there (that is what a clothoid does): from 0 to 1 / (R T)
    k_rate = track.curvature(np.array([12.0 - eps, 12.0 + eps]))[1]
    assert k_rate == pytest.approx([0.0, 1.0 / (10.0 * 4.0)], rel=1e-12)


def test_a_closed_track_closes_and_repeats():
    """A stadium: two 50 m straights and two 180-degree turns of R = 15 m with 8 m clothoids."""
    stadium = [{"length": 50.0}, {"radius": 15.0, "angle_deg": 180.0, "transition": 8.0}] * 2
    track = ip.make_path(spec(stadium, closed=True, heading_deg=10.0))
    assert track.period == pytest.approx(2 * 50.0 + 2 * (15.0 * np.pi + 8.0), rel=1e-15)
    assert track.closed and track.length == np.inf
    x, y = track.position(np.array([0.0, track.period - 1e-12]))
    assert (x[1], y[1]) == pytest.approx((x[0], y[0]), abs=1e-9)
    end_heading = track.end[2]
    assert end_heading == pytest.approx(10.0 * DEG + 2 * np.pi, rel=1e-15)
    s = np.linspace(0.0, track.period, 777) + 1e-3 * np.pi  # off the joints, where dkappa/ds jumps
    for a, b in zip(track.curvature(s + track.period), track.curvature(s)):
        assert a == pytest.approx(b, abs=1e-12)
    xa, ya = track.position(s + 3 * track.period)
    xb, yb = track.position(s)
    assert np.max(np.hypot(xa - xb, ya - yb)) < 1e-9


def test_the_track_is_described_in_words():
    d = spec().model_dump(mode="json")
    assert describe_path(d) == ("a track of 3 straight(s) and 3 turn(s) of radius 6–25 m, each entered and left "
                                "by clothoids of 4–9 m, 70.06 m long")
    stadium = [{"length": 50.0}, {"radius": 15.0, "angle_deg": 180.0, "transition": 8.0}] * 2
    assert describe_path(spec(stadium, closed=True, heading_deg=5.0).model_dump(mode="json")) == (
        "a track of 2 straight(s) and 2 turn(s) of radius 15 m, each entered and left by clothoids of 8 m, "
        "210.2 m long (a closed loop), starting at a heading of 5°")


# ----------------------------------------------------------------------------- refusals


def scenario_with(path: dict, **top) -> dict:
    return {"inputs": {"path": {"type": "clothoid_track", **path}, "speed": {"type": "constant", "speed": 4.0}},
            "controllers": [{"name": "PD", "law": "pd"}], "duration": 10.0, **top}


IMPOSSIBLE = [
    ({"segments": [{"length": 5.0}, {"radius": 10.0, "angle_deg": 30.0, "transition": 8.0}]},
     "inputs.path.segments.1.transition: two clothoids of 8 m into an arc of radius 10 m turn the heading by "
     "45.84 deg, more than the turn's 30 deg; at most 5.236 m (radius x |angle|)"),
    ({"segments": [{"length": 5.0, "radius": 10.0}]},
     "inputs.path.segments.0: give length (a straight) or radius, angle_deg and transition (a turn), not both "
     "(got length and radius)"),
    ({"segments": [{"radius": 10.0, "angle_deg": 30.0}]},
     "inputs.path.segments.0: a turn needs radius, angle_deg and transition; transition missing (a straight: "
     "give length alone)"),
    ({"segments": [{"radius": 10.0, "angle_deg": 0.0, "transition": 1.0}]},
     "inputs.path.segments.0: angle_deg must not be 0 (a straight: give length)"),
    ({"segments": [{"length": 5.0}, {"radius": 10.0, "angle_deg": 90.0, "transition": 0.0}]},
     "inputs.path.segments.1.transition: Input should be greater than 0, got 0.0"),
    ({"segments": [{"length": 50.0}, {"radius": 15.0, "angle_deg": 180.0, "transition": 8.0}], "closed": True},
     "inputs.path.closed: the turns' angle_deg add up to 180 deg, not a whole number of turns (a multiple of 360): "
     "the track cannot end at its start heading"),
    ({"segments": [{"length": 50.0}, {"radius": 15.0, "angle_deg": 180.0, "transition": 8.0}, {"length": 49.0},
                   {"radius": 15.0, "angle_deg": 180.0, "transition": 8.0}], "closed": True},
     "inputs.path.closed: the track ends at (x, y) = (1, 0) m relative to its start, 1 m away from it: a closed "
     "track must end where it starts"),
    ({"segments": []}, "inputs.path.segments: List should have at least 1 item after validation, not 0, got []"),
]


@pytest.mark.parametrize("path, line", IMPOSSIBLE, ids=range(len(IMPOSSIBLE)))
def test_an_impossible_geometry_is_refused_with_one_line_naming_the_field(path, line):
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(scenario_with(path))
    assert err.value.lines() == [line]


def test_an_open_track_shorter_than_the_run_is_refused_by_the_planner():
    data = scenario_with({"segments": [{"length": 30.0}]})
    p = ip.Planner(scenario_from_dict(data).inputs)
    with pytest.raises(ScenarioError) as err:
        p.check(10.0, 0.001)
    assert err.value.lines() == ["inputs.path: the path is 30 m long but the speed profile travels 40 m in 10.0 s "
                                 "(shorten the run or set closed: true)"]


def test_the_whipple_plant_refuses_it_like_triangle_steering():
    """Its roll equation contains delta''; on a clothoid track the steering rate jumps."""
    data = study_dict("benchmark_bicycle")
    data["inputs"]["path"] = {"type": "clothoid_track", "segments": [{"length": 20.0}]}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert err.value.lines() == [
        "inputs.path: a clothoid track is not twice differentiable in time (its curvature rate, and so the steering "
        "rate, jumps where a clothoid begins or ends), and the whipple plant's roll equation contains the steer "
        "acceleration; use another path type"]


# ----------------------------------------------------------------------------- planner and simulation


def test_the_planners_steering_is_the_closed_form():
    """At constant speed v, s = v t: delta = atan(w kappa(v t)) and on a clothoid
    delta_dot = w c v / (1 + (w kappa)^2), c = 1 / (R T) the curvature rate."""
    v, w = 4.0, 0.84
    p = ip.Planner(sc.Inputs.model_validate({"path": {"type": "clothoid_track", "segments": SEGMENTS},
                                             "speed": {"type": "constant", "speed": v}}))
    pieces = expected_pieces(SEGMENTS)
    t = np.linspace(0.0, 70.0 / v, 20001)
    delta, delta_dot = p.signals(t).steering(w)
    kappa = np.array([kappa_ref(v * ti, pieces) for ti in t])
    rate = np.array([next((k1 - k0) / length for s0, length, k0, k1 in pieces if s0 <= v * ti < s0 + length)
                     for ti in t])
    assert delta == pytest.approx(np.arctan(w * kappa), abs=1e-14)
    assert delta_dot == pytest.approx(w * rate * v / (1.0 + (w * kappa) ** 2), abs=1e-13)
    # on the first clothoid the steering rate is w v / (R T) at its start
    i = np.searchsorted(t, 12.0 / v + 1e-9)
    assert delta_dot[i] == pytest.approx(w * v / 40.0, rel=1e-6)


def test_a_simulation_on_the_study_track_meets_the_closed_forms():
    """studies/clothoid_track.yaml at 5 m/s: on each clothoid the yaw acceleration is
    v^2 / (R T); on the first arc PD settles at the steady lean K_p theta = C cos theta +
    G sin theta, C = m h psi_dot (v + h psi_dot sin theta), psi_dot = v / R; and the
    longer the transition, the smaller PD's peak roll rate and torque in the turn."""
    scen = load_scenario(study_path("clothoid_track"))
    res = simulate(scen)
    ts = res.timeseries
    v = scen.inputs.speed.speed
    segs = scen.inputs.path.segments
    turns = [(i, s) for i, s in enumerate(segs) if s.radius is not None]
    bounds = np.concatenate([[0.0], np.cumsum([s.length if s.length is not None
                                               else s.radius * abs(s.angle_deg) * DEG + s.transition
                                               for s in segs])]) / v
    pd_ = ts[ts.controller == "PD"]
    t, theta = pd_.time_s.to_numpy(), pd_.theta_rad.to_numpy()
    peaks = []
    for i, seg in turns:
        window = (t >= bounds[i]) & (t < bounds[i + 1] + 2.0)
        on_clothoid = (t > bounds[i] + 0.01) & (t < bounds[i] + seg.transition / v - 0.01)
        assert pd_.psi_ddot_rad_s2.to_numpy()[on_clothoid] == pytest.approx(
            np.copysign(v * v / (seg.radius * seg.transition), seg.angle_deg), rel=1e-9)
        peaks.append((np.abs(pd_.theta_dot_rad_s.to_numpy()[window]).max(),
                      np.abs(pd_.tau_Nm.to_numpy()[window]).max()))
    assert [s.transition for _, s in turns] == sorted(s.transition for _, s in turns)
    assert peaks[0][0] > peaks[1][0] > peaks[2][0] and peaks[0][1] > peaks[1][1] > peaks[2][1]
    # the steady lean at the end of the first arc (3.6 s of arc, the slow pole's time constant 0.29 s)
    i, seg = turns[0]
    t_end = bounds[i + 1] - seg.transition / v - 0.05
    m, h, g = scen.scooter.mass, scen.scooter.com_height, scen.gravity
    psid = v / seg.radius
    c = scen.controller("PD")
    lean = brentq(lambda th: c.kp * th - m * h * psid * (v + h * psid * math.sin(th)) * math.cos(th)
                  - m * g * h * math.sin(th), 0.0, 0.5)
    assert theta[np.searchsorted(t, t_end)] == pytest.approx(lean, rel=1e-5)
