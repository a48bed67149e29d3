"""time_step: auto: the time lattice, the inputs' breakpoints, and the chosen step against an
independent reference (an adaptive high-order solution of the same equations)."""

from __future__ import annotations

import copy
from fractions import Fraction

import numpy as np
import pytest

from escooter_cli import ScenarioError, scenario_from_dict, simulate
from escooter_cli.autostep import choose_step, time_lattice
from escooter_cli.engine import P
from escooter_cli.inputs import Planner
from escooter_cli.reference import solve_reference

from .conftest import study_dict


def _straight(**changes) -> dict:
    d = {"duration": 4.0, "time_step": "auto", "initial": {"roll_deg": 3.0},
         "inputs": {"steering": {"type": "constant", "angle_deg": 0.0}, "speed": {"type": "constant", "speed": 3.0}},
         "controllers": [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 60.0}]}
    d.update(changes)
    return d


def test_the_lattice_divides_every_time_of_the_study():
    """L = gcd(4, 0.01, 1/200, 0.015, 1.25, 1.65) = 5 ms: a 200 Hz period, a 15 ms delay and
    the ends of a 0.4 s step at 1.25 s, worked out by hand."""
    d = _straight(inputs={"steering": {"type": "step", "angle_deg": 2.0, "time": 1.25, "transition_time": 0.4},
                          "speed": {"type": "constant", "speed": 3.0}},
                  controllers=[{"name": "PD", "law": "pd", "kp": 300.0, "kd": 60.0, "control_rate_hz": 200.0,
                                "delay": 0.015}])
    sc = scenario_from_dict(d)
    L, off = time_lattice(sc, Planner(sc.inputs))
    assert L == Fraction(1, 200) and off == ()
    # a 300 Hz period is no decimal, but a fraction: L = 1/300 s with the other times
    d["controllers"][0].update(control_rate_hz=300.0, delay=0.01)
    d["inputs"]["steering"].update(time=1.0, transition_time=0.5)
    sc = scenario_from_dict(d)
    assert time_lattice(sc, Planner(sc.inputs))[0] == Fraction(1, 300)


def test_the_inputs_breakpoints():
    """Corners and knots where a derivative of the inputs jumps, in time."""
    tri = scenario_from_dict(_straight(inputs={"steering": {"type": "triangle", "amplitude_deg": 1.0, "period": 0.8},
                                               "speed": {"type": "constant", "speed": 3.0}}))
    # delta = A tri(t / P + 1/4): corners at P/4 + k P/2
    assert Planner(tri.inputs).breakpoints(2.0) == pytest.approx([0.2, 0.6, 1.0, 1.4, 1.8], abs=1e-15)
    lane = scenario_from_dict(_straight(duration=8.0, inputs={
        "path": {"type": "lane_change", "offset": 1.0, "length": 6.0, "start": 4.5},
        "speed": {"type": "constant", "speed": 3.0}}))
    planner = Planner(lane.inputs)
    t = planner.breakpoints(8.0)
    # at 3 m/s the lane change starts 4.5 m in; its arc length is int_0^L sqrt(1 + y'^2) dx
    from scipy import integrate

    x = np.linspace(0.0, 6.0, 20001)
    q = x / 6.0
    arc = integrate.simpson(np.sqrt(1.0 + (30.0 * q**2 * (1 - q) ** 2 / 6.0) ** 2), x=x)
    assert t == pytest.approx([1.5, (4.5 + arc) / 3.0], rel=1e-9)
    sc = lane.model_copy(update={"time_step": "auto"})
    L, off = time_lattice(sc, planner)
    assert L == Fraction(1, 100) and len(off) == 1  # the end is no fraction of a second: stated in the note
    assert off[0] == pytest.approx((4.5 + arc) / 3.0, rel=1e-9)


def test_the_triangle_corners_set_the_lattice():
    """A period of 0.5397 s puts corners at 0.134925 + k 0.26985 s: L = 25 us."""
    d = study_dict("bound_stress")
    d["time_step"] = "auto"
    sc = scenario_from_dict(d)
    assert time_lattice(sc, Planner(sc.inputs))[0] == Fraction(25, 10**6)


def test_auto_step_refuses_continuous_noise():
    d = _straight(controllers=[{"name": "N", "law": "pd", "kp": 300.0, "kd": 60.0,
                                "measurement": {"roll_noise_std_deg": 0.1}}])
    with pytest.raises(ScenarioError) as err:
        choose_step(scenario_from_dict(d))
    (line,) = err.value.lines()
    assert line.startswith("time_step: auto: controller N has sensor noise under continuous-time control")


def test_the_scenario_validates_auto_and_refuses_other_words():
    assert scenario_from_dict(_straight()).time_step == "auto"
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(_straight(time_step="fast"))
    assert "time_step" in err.value.lines()[0]


def _independent_peaks(res):
    """max |theta| and max |theta_dot| over the window of each controller from solve_ivp
    (DOP853, rtol 1e-12) evaluated on the chosen step's grid: the same sampled maxima, from
    a solution whose error is far below the tolerance."""
    prep = res.prepared
    sc = prep.scenario
    h = sc.time_step
    t = np.arange(sc.n_steps + 1) * h
    out = []
    for row in prep.params:
        sol = solve_reference(prep.planner, row, sc.duration, t_eval=t, rtol=1e-12, atol=1e-14, method="DOP853")
        w = t >= row[P["settle_time"]] - 1e-9 * h
        out.append((np.max(np.abs(sol.y[0][w])), np.max(np.abs(sol.y[1][w]))))
    return np.array(out)


@pytest.mark.slow
def test_the_chosen_step_meets_the_tolerance_against_an_independent_solution():
    """The paper's lemniscate, 8 s, four controllers: the step chosen is a whole fraction of the
    output interval, larger than the shipped 1 ms, and the peaks at it lie within the stated
    tolerance of an adaptive high-order solution of the same equations."""
    d = study_dict("paper")
    d.pop("uncertainty", None)
    d.update(duration=8.0, time_step="auto")
    res = simulate(scenario_from_dict(d))
    choice = res.scenario._step_choice
    h = res.scenario.time_step
    assert h == choice.time_step and h > 1e-3
    k = d["analysis"].get("output_interval", 0.01) / h
    assert abs(k - round(k)) < 1e-9
    assert res.notes[0].startswith(f"time_step auto: {h * 1e3:.4g} ms")
    got = res.summary[["theta_max_rad", "theta_dot_max_rad_s"]].to_numpy(float)
    assert np.abs(got - _independent_peaks(res)).max() <= 1e-6
    # a tolerance 1000 times tighter needs a smaller step, and meets it too
    d["analysis"] = dict(d.get("analysis", {}), step_tolerance_rad=1e-9)
    fine = simulate(scenario_from_dict(d))
    assert fine.scenario.time_step < h
    got = fine.summary[["theta_max_rad", "theta_dot_max_rad_s"]].to_numpy(float)
    assert np.abs(got - _independent_peaks(fine)).max() <= 1e-9


@pytest.mark.slow
def test_a_monte_carlo_with_auto_step_is_independent_of_the_chunks():
    """The step is chosen once, on the nominal scenario, before the runs are cut into chunks."""
    from escooter_cli.montecarlo import run_montecarlo

    d = study_dict("paper_montecarlo")
    d.update(duration=4.0, time_step="auto")
    sc = scenario_from_dict(d)
    a = run_montecarlo(sc, runs=40, seed=3, chunk_size=7)
    b = run_montecarlo(copy.deepcopy(sc), runs=40, seed=3, chunk_size=40)
    assert a.scenario.time_step == b.scenario.time_step == choose_step(sc).time_step
    assert a.runs.equals(b.runs)
