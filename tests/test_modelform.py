"""The model-form study: the e-scooter parameter set, its one-body and Karnopp members, the
one-at-a-time omissions and the side-by-side table (escooter_cli.modelform).

Independent references: the paper's Table I (studies/paper.yaml, docs/model.md section 4),
sums over the parts written out here, the Kane-derived linearised equations of the whipple
plant (T_xx = M11 and m_T z_T = K0_11 of Meijaard et al. 2007) and the paper's linearised
roll equation built from escooter_cli.model.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from escooter_cli import load_scenario, model, scenario_from_dict
from escooter_cli.modelform import OMISSIONS, omission_scenarios, omission_variants, omit, one_body, plant_comparison
from escooter_cli.plants import whipple
from escooter_cli.plants.params import Body, Inertia, WhipplePlant, Wheel, parameter_vector

from .conftest import STUDIES, study_dict

G = 9.81
MEMBERS = ("paper", "model_form_karnopp", "model_form")


@pytest.fixture(scope="module")
def escooter():
    return load_scenario(STUDIES / "model_form.yaml")


@pytest.fixture(scope="module")
def table_one():
    return load_scenario(STUDIES / "paper.yaml").scooter


def _sums(plant):
    """Total mass, COM ahead and above, and the roll inertia about the contact line, summed
    part by part (wheels at their axles; I_xx of a wheel is about a diameter)."""
    rw, fw, b, h = plant.rear_wheel, plant.front_wheel, plant.rear_frame, plant.front_assembly
    parts = [(rw.mass, 0.0, rw.radius, rw.inertia_xx), (b.mass, b.com_x, -b.com_z, b.inertia.xx),
             (h.mass, h.com_x, -h.com_z, h.inertia.xx), (fw.mass, plant.wheelbase, fw.radius, fw.inertia_xx)]
    m = sum(p[0] for p in parts)
    x = sum(p[0] * p[1] for p in parts) / m
    z = sum(p[0] * p[2] for p in parts) / m
    contact = sum(p[3] + p[0] * p[2] ** 2 for p in parts)
    return m, x, z, contact


def test_escooter_set_reproduces_table_one(escooter, table_one):
    """Mass, centre of mass and roll inertia of the multibody set are Table I's: I_theta is the
    roll moment about the centre of mass, so the roll inertia about the contact line is
    M = I_theta + m h^2 = 2.1584 kg m^2 (docs/model.md), which is the whipple plant's T_xx."""
    t = table_one
    m, x, z, contact = _sums(escooter.plant)
    M_paper = model.total_roll_inertia(t.roll_inertia, t.mass, t.com_height)
    assert M_paper == pytest.approx(2.1584, abs=1e-12)
    assert m == pytest.approx(t.mass, abs=1e-12)
    assert x == pytest.approx(t.com_distance, abs=1e-6)
    assert z == pytest.approx(t.com_height, abs=1e-6)
    assert contact == pytest.approx(M_paper, rel=2e-6)
    assert escooter.plant.wheelbase == t.wheelbase
    # the Kane derivation's linearised roll row: M11 = T_xx, K0_11 = m_T z_T (z down)
    M, _C1, K0, _K2 = whipple.linear_matrices(parameter_vector(escooter.plant, G))
    assert M[0, 0] == pytest.approx(M_paper, rel=2e-6)
    assert G * K0[0, 0] == pytest.approx(-model.gravity_torque(t.mass, t.com_height, G), rel=2e-6)
    # the controllers' one-body model is Table I too
    assert escooter.scooter == t


def test_one_body_lumping_against_closed_forms():
    """Two point masses and a body: the parallel-axis sums written out by hand."""
    plant = WhipplePlant(
        type="whipple", wheelbase=1.0, trail=0.05, steer_axis_tilt_deg=10.0,
        rear_wheel=Wheel(radius=0.2, mass=2.0, inertia_xx=0.02, inertia_yy=0.04),
        front_wheel=Wheel(radius=0.2, mass=2.0, inertia_xx=0.02, inertia_yy=0.04),
        rear_frame=Body(mass=6.0, com_x=0.5, com_z=-0.6, inertia=Inertia(xx=0.3, yy=0.4, zz=0.2, xz=0.05)),
        front_assembly=Body(mass=0.0, com_x=0.9, com_z=-0.5))
    ob = one_body(plant)
    m = 10.0
    x, z = 0.5, (2 * 0.2 + 2 * 0.2 + 6 * 0.6) / m           # by symmetry x = 0.5
    assert ob.mass == m and ob.com_distance == pytest.approx(x) and ob.com_height == pytest.approx(z)
    dz = [0.2 - z, 0.6 - z, 0.2 - z]
    dx = [-0.5, 0.0, 0.5]
    ms = [2.0, 6.0, 2.0]
    assert ob.roll_inertia == pytest.approx(0.02 + 0.3 + 0.02 + sum(mi * d * d for mi, d in zip(ms, dz)))
    assert ob.pitch_inertia == pytest.approx(0.04 + 0.4 + 0.04 + sum(mi * (a * a + b * b)
                                                                     for mi, a, b in zip(ms, dx, dz)))
    assert ob.yaw_inertia == pytest.approx(0.02 + 0.2 + 0.02 + sum(mi * a * a for mi, a in zip(ms, dx)))
    # the tensor element -integral (x - x_T)(z_down - z_T) dm: z_down = -height
    assert ob.product_xz == pytest.approx(0.05 - sum(mi * a * (-b) for mi, a, b in zip(ms, dx, dz)))
    assert ob.contact_roll_inertia == pytest.approx(ob.roll_inertia + m * z * z)
    M = whipple.linear_matrices(parameter_vector(plant, G))[0]
    assert M[0, 0] == pytest.approx(ob.contact_roll_inertia, rel=1e-12)


def test_karnopp_member_is_the_same_body(escooter):
    k = load_scenario(STUDIES / "model_form_karnopp.yaml")
    ob = one_body(escooter.plant)
    assert k.plant.type == "karnopp"
    assert k.plant.pitch_inertia == pytest.approx(ob.pitch_inertia, abs=1e-6)
    assert k.plant.yaw_inertia == pytest.approx(ob.yaw_inertia, abs=1e-6)
    assert k.scooter.roll_inertia == pytest.approx(ob.roll_inertia, abs=1e-6)


def test_members_differ_only_in_the_plant():
    """The three members ride the same path, speed and handlebar schedule with the same controllers."""
    resolved = []
    for name in MEMBERS:
        d = load_scenario(STUDIES / f"{name}.yaml").model_dump()
        for key in ("plant", "title", "description"):
            d.pop(key)
        resolved.append(d)
    assert resolved[0] == resolved[1] == resolved[2]
    assert [load_scenario(STUDIES / f"{n}.yaml").plant.type for n in MEMBERS] == ["paper", "karnopp", "whipple"]


def test_omission_variants_keep_the_one_body_scooter(escooter):
    ref = one_body(escooter.plant)
    M_ref = whipple.linear_matrices(parameter_vector(escooter.plant, G))[0][0, 0]
    names = [n for n, _, _ in omission_variants(escooter.plant)]
    assert names == ["all_omitted"] + [f"only_{o}" for o in OMISSIONS] + ["full"]
    for name, _, plant in omission_variants(escooter.plant):
        ob = one_body(plant)
        assert (ob.mass, ob.com_distance, ob.com_height) == pytest.approx((ref.mass, ref.com_distance,
                                                                           ref.com_height), abs=1e-12), name
        assert ob.roll_inertia == pytest.approx(ref.roll_inertia, abs=1e-12), name
        assert whipple.linear_matrices(parameter_vector(plant, G))[0][0, 0] == pytest.approx(M_ref, rel=1e-12)


def test_each_variant_switches_on_one_omission_alone(escooter):
    full = escooter.plant
    v = {n: p for n, _, p in omission_variants(full)}
    on = {
        "trail": lambda p: p.trail == full.trail,
        "steer_tilt": lambda p: p.steer_axis_tilt_deg == full.steer_axis_tilt_deg,
        "front_assembly": lambda p: p.front_assembly.mass == full.front_assembly.mass,
        "wheel_inertia": lambda p: p.front_wheel.inertia_yy == full.front_wheel.inertia_yy > 0,
        "body_inertia": lambda p: p.rear_frame.inertia.xz != 0.0 or p.rear_frame.inertia.yy != p.rear_frame.inertia.zz,
    }
    off = {
        "trail": lambda p: p.trail == 0.0,
        "steer_tilt": lambda p: p.steer_axis_tilt_deg == 0.0,
        "front_assembly": lambda p: p.front_assembly.mass == 0.0,
        "wheel_inertia": lambda p: p.front_wheel.mass == p.rear_wheel.mass == p.front_wheel.inertia_yy == 0.0,
        "body_inertia": lambda p: p.rear_frame.inertia.xz == 0.0 and p.rear_frame.inertia.yy == p.rear_frame.inertia.zz,
    }
    for o in OMISSIONS:
        assert all(off[k](v["all_omitted"]) for k in OMISSIONS)
        assert on[o](v[f"only_{o}"]), o
        assert all(off[k](v[f"only_{o}"]) for k in OMISSIONS if k != o), o
    assert all(on[k](full) for k in OMISSIONS)
    # with every other omission applied the rear frame is the whole scooter: no product, no Karnopp term
    ob = one_body(v["all_omitted"])
    assert abs(ob.product_xz) < 1e-15 and ob.pitch_inertia == pytest.approx(ob.yaw_inertia, abs=1e-15)
    with pytest.raises(ValueError, match="unknown omissions"):
        omit(full, ["gyro"])


@pytest.mark.parametrize("v", [0.0, 1.5, 5.0])
def test_all_omitted_is_the_papers_linearised_roll_equation(escooter, table_one, v):
    """M theta'' = tau + (m h r v / w) delta' + (m h v^2 / w) delta + m g h theta (docs/model.md),
    with the handlebar prescribed: the first rows of M, v C1, g K0 + v^2 K2 in project signs."""
    name, _, plant = omission_variants(escooter.plant)[0]
    assert name == "all_omitted"
    t = table_one
    M, C1, K0, K2 = (whipple.to_project_signs(x) for x in whipple.linear_matrices(parameter_vector(plant, G)))
    m, h, r, w = t.mass, t.com_height, t.com_distance, t.wheelbase
    c_delta = model.centrifugal_torque(m, h, r, v / w, 0.0, v, 0.0, model.CORRECTED)
    c_rate = model.centrifugal_torque(m, h, r, 0.0, v / w, v, 0.0, model.CORRECTED)
    Mb = model.total_roll_inertia(t.roll_inertia, m, h)
    np.testing.assert_allclose(M[0], [Mb, 0.0], rtol=2e-6, atol=1e-9)
    np.testing.assert_allclose(v * C1[0], [0.0, -c_rate], rtol=2e-6, atol=1e-9)
    np.testing.assert_allclose(G * K0[0] + v * v * K2[0], [-model.gravity_torque(m, h, G), -c_delta],
                               rtol=2e-6, atol=1e-9)
    # and the full plant is not: trail, tilt and the front assembly couple the steer acceleration
    Mf = whipple.to_project_signs(whipple.linear_matrices(parameter_vector(escooter.plant, G))[0])
    assert abs(Mf[0, 1]) > 0.05


_OMISSION_HEAD = (
    "# The model-form gap, one omission at a time: {words}\n"
    "# Generated from studies/model_form.yaml by escooter_cli.modelform.omission_scenarios (the same\n"
    "# scooter to the one-body model; path, speeds and controllers unchanged). Regenerate all of\n"
    "# them with `python -m tests.test_modelform` after changing model_form.yaml.\n"
    "#   escooter simulate studies/model_form_{name}.yaml --out out/mf_{name}\n"
    "# Units: SI; angles in degrees; plant axes x forward, z down. Reference: `escooter schema`.\n")


def omission_study_files() -> dict[str, str]:
    """The text of each one-at-a-time study, from studies/model_form.yaml."""
    out = {}
    for name, d in omission_scenarios(study_dict("model_form")):
        words = d["description"].split(": ", 1)[1].split(". ")[0] + "."
        out[f"model_form_{name}.yaml"] = (_OMISSION_HEAD.format(name=name, words=words)
                                          + yaml.safe_dump(d, sort_keys=False, allow_unicode=True, width=100))
    return out


def test_shipped_omission_studies_are_the_generated_ones():
    generated = omission_study_files()
    assert list(generated) == [f"model_form_{n}.yaml" for n in ["all_omitted"] + [f"only_{o}" for o in OMISSIONS]]
    for name, text in generated.items():
        assert (STUDIES / name).read_text(encoding="utf-8") == text, name
        d = yaml.safe_load(text)
        assert load_scenario(STUDIES / name).model_dump() == scenario_from_dict(d).model_dump()


def test_plant_comparison_side_by_side():
    a = pd.DataFrame({"controller": ["PD", "PDFL"], "theta_max_deg": [2.0, 0.0], "tau_peak_Nm": [50.0, 40.0],
                      "steer_torque_peak_Nm": [1.0, 2.0]})
    b = pd.DataFrame({"controller": ["PDFL", "PD"], "theta_max_deg": [0.5, 3.0], "tau_peak_Nm": [44.0, 55.0],
                      "steer_torque_peak_Nm": [3.0, 1.5]})
    t = plant_comparison({"paper": a, "whipple": b})
    row = t[(t.controller == "PD") & (t.quantity.str.startswith("peak |τ|"))].iloc[0]
    assert (row["paper"], row["whipple"], row["whipple vs paper [%]"]) == (50.0, 55.0, pytest.approx(10.0))
    row = t[(t.controller == "PDFL") & (t.quantity.str.startswith("max |θ|"))].iloc[0]
    assert np.isnan(row["whipple vs paper [%]"])          # no per cent of a zero reference
    row = t[(t.controller == "PD") & (t.quantity.str.contains("steer servo"))].iloc[0]
    assert row["whipple vs paper [%]"] == pytest.approx(50.0)
    # only columns every table has
    assert set(t.quantity) == {"max |θ| after t_s [deg]", "peak |τ| [N m]", "steer torque peak [N m] (steer servo)"}


def test_the_steer_servo_torque_is_shown_when_only_the_multibody_output_has_it():
    # the one-body plants have no steer to hold: their summary.csv has no steer torque, the
    # whipple output's has; the comparison shows it, blank for the one-body plant, no per cent
    a = pd.DataFrame({"controller": ["PD"], "theta_max_deg": [2.0], "tau_peak_Nm": [50.0]})
    b = pd.DataFrame({"controller": ["PD"], "theta_max_deg": [3.0], "tau_peak_Nm": [55.0],
                      "steer_torque_peak_Nm": [2.66]})
    t = plant_comparison({"paper": a, "whipple": b})
    row = t[t.quantity.str.contains("steer servo")].iloc[0]
    assert row["whipple"] == 2.66 and np.isnan(row["paper"]) and np.isnan(row["whipple vs paper [%]"])


def test_shipped_yaml_labels_every_estimate():
    """Each number of the plant section carries a comment: estimated (with its reasoning
    above it), from Table I, or Table I itself."""
    text = (STUDIES / "model_form.yaml").read_text(encoding="utf-8")
    plant = text[text.index("\nplant:"):text.index("\ninitial:")]
    lines = [ln for ln in plant.splitlines() if ":" in ln and not ln.strip().startswith("#")]
    numeric = [ln for ln in lines if any(ch.isdigit() for ch in ln.split(":", 1)[1].split("#")[0])]
    assert len(numeric) >= 15
    for ln in numeric:
        assert "#" in ln and any(w in ln.split("#", 1)[1] for w in ("estimated", "Table I", "as the rear",
                                                                       "half of")), ln
    assert yaml.safe_load(text)["plant"]["type"] == "whipple"


# ----------------------------------------------------------------------------- sampling the plant's keys


def _with_uncertainty(name, parameters, runs=16):
    d = study_dict(name)
    d["uncertainty"] = {"runs": runs, "seed": 3, "plan": "random", "reservoir": 0, "parameters": parameters}
    return d


def test_geometry_keys_are_sampleable_and_reach_each_runs_plant():
    """Each run's sampled geometry reaches its plant model and the engine's parameter columns
    (the whipple columns of its row are the parameter vector of its plant, and M, G its own)."""
    from escooter_cli.engine import P, loop_constants
    from escooter_cli.params import build_params
    from escooter_cli.plants.whipple_plant import COLUMNS
    from escooter_cli.uncertainty import make_design, sampled_plants

    d = _with_uncertainty("model_form", {
        "plant.trail": {"distribution": "uniform", "low": 0.01, "high": 0.05},
        "plant.rear_frame.inertia.zz": {"distribution": "uniform", "low": 0.95, "high": 1.0, "relative": True},
        "plant.steer_axis_tilt_deg": {"distribution": "fixed", "value": 12.0}})
    sc = scenario_from_dict(d)
    design = make_design(sc)
    plants = sampled_plants(sc, design)
    ctrl = sc.controllers[0]
    rows = build_params(sc, ctrl, True, design.runs, *design.per_controller(ctrl.name))
    whipple_rows = rows[:, [P[c] for c in COLUMNS]]
    M_engine = loop_constants(rows)[0]
    j_trail = [dim.key for dim in design.dims].index("plant.trail")
    j_yy = [dim.key for dim in design.dims].index("plant.rear_frame.inertia.zz")
    for i, pl in enumerate(plants):
        assert pl.trail == design.values[i, j_trail]
        assert pl.rear_frame.inertia.zz == pytest.approx(design.values[i, j_yy] * 0.246, rel=1e-15)
        assert pl.steer_axis_tilt_deg == 12.0
        assert pl.front_assembly == sc.plant.front_assembly       # the rest as in the file
        p = parameter_vector(pl, sc.gravity)
        np.testing.assert_array_equal(whipple_rows[i], np.delete(p, whipple.P["g"]))
        assert M_engine[i] == pytest.approx(whipple.linear_matrices(p)[0][0, 0], rel=1e-14)
    assert len({pl.trail for pl in plants}) == design.runs


@pytest.mark.parametrize("name, key, dist, words", [
    ("paper", "plant.trail", {"distribution": "uniform", "low": 0.0, "high": 0.1},
     "the paper plant has no sampleable keys"),
    ("model_form", "plant.pitch_inertia", {"distribution": "uniform", "low": 1.0, "high": 2.0},
     "not a key of the whipple plant; use one of plant.wheelbase"),
    ("model_form_karnopp", "plant.trail", {"distribution": "uniform", "low": 0.0, "high": 0.1},
     "not a key of the karnopp plant; use one of plant.pitch_inertia, plant.yaw_inertia"),
    ("model_form", "plant.front_assembly.type", {"distribution": "uniform", "low": 0.0, "high": 1.0},
     "not a sampleable key"),
])
def test_plant_keys_of_another_plant_are_refused(cli, tmp_path, name, key, dist, words):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(_with_uncertainty(name, {key: dist})))
    res = cli("validate", path)
    assert res.exit_code == 2 and f"uncertainty.parameters.{key}" in res.stderr and words in res.stderr, res.output
    assert "Traceback" not in res.output


@pytest.mark.parametrize("key, dist, words", [
    ("plant.steer_axis_tilt_deg", {"distribution": "uniform", "low": 80.0, "high": 95.0},
     "sampled values fall outside the allowed range (> -90, < 90)"),
    ("plant.front_assembly.mass", {"distribution": "normal", "mean": 0.2, "std": 1.0},
     "sampled values fall outside the allowed range (>= 0)"),
    ("plant.front_wheel.inertia_yy", {"distribution": "uniform", "low": 0.012, "high": 0.02},
     "samples a plant that is not physical"),
])
def test_unphysical_sampled_plants_are_refused_naming_the_key(cli, tmp_path, key, dist, words):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(_with_uncertainty("model_form", {key: dist})))
    res = cli("validate", path)
    assert res.exit_code == 2 and key in res.stderr and words in res.stderr, res.output
    assert "Traceback" not in res.output


def test_shipped_geometry_study_samples_physical_plants():
    from escooter_cli.uncertainty import make_design, sampled_plants

    sc = load_scenario(STUDIES / "model_form_geometry.yaml")
    plants = sampled_plants(sc, make_design(sc))
    assert len(plants) == sc.uncertainty.runs
    assert {k.split(".", 1)[0] for k in sc.uncertainty.parameters} == {"plant"}
    base = sc.model_dump()
    ref = load_scenario(STUDIES / "model_form.yaml").model_dump()
    for key in ("uncertainty", "title", "description"):
        base.pop(key), ref.pop(key, None)
    assert base == ref        # the multibody member, with its geometry uncertain


@pytest.mark.slow
def test_sampled_geometry_changes_the_runs():
    """Guards the engine's use of the sampled plants: runs of different trails must differ."""
    from escooter_cli.montecarlo import run_montecarlo

    d = _with_uncertainty("model_form", {"plant.trail": {"distribution": "uniform", "low": 0.0, "high": 0.06}}, 8)
    d["duration"] = 5.0
    mc = run_montecarlo(scenario_from_dict(d))
    runs = mc.runs[mc.runs.controller == "PD"]
    assert runs["plant.trail_m"].nunique() == 8
    # the peak torque is the initial roll's (K_p theta_0 at t = 0, whatever the geometry)
    for col in ("theta_max_rad", "tau_rms_Nm", "steer_torque_rms_Nm"):
        assert runs[col].nunique() == 8, col


# ----------------------------------------------------------------------------- the report


@pytest.fixture(scope="module")
def two_plants(tmp_path_factory):
    """A paper-plant output and a copy relabelled as another plant of the same scenario with
    10 % more peak torque (the report reads files; it does not simulate)."""
    import json
    import shutil

    from typer.testing import CliRunner

    from escooter_cli.cli import app

    base = tmp_path_factory.mktemp("plants")
    d = study_dict("paper")
    d["duration"] = 4.0
    path = base / "paper_short.yaml"
    path.write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(app, ["simulate", str(path), "--out", str(base / "one")], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    other = base / "other"
    shutil.copytree(base / "one", other)
    sc = yaml.safe_load((other / "scenario.resolved.yaml").read_text())
    sc["plant"] = {"type": "karnopp", "pitch_inertia": 1.366274, "yaw_inertia": 0.870705}
    (other / "scenario.resolved.yaml").write_text(yaml.safe_dump(sc, sort_keys=False))
    s = pd.read_csv(other / "summary.csv")
    s["tau_peak_Nm"] *= 1.1
    s.to_csv(other / "summary.csv", index=False)
    m = json.loads((other / "manifest.json").read_text())
    m["plant"] = "karnopp"
    (other / "manifest.json").write_text(json.dumps(m))
    return base / "one", other


def test_manifest_records_the_plant(two_plants):
    import json

    assert json.loads((two_plants[0] / "manifest.json").read_text())["plant"] == "paper"


def test_report_puts_plants_side_by_side(two_plants, tmp_path):
    from escooter_cli.report import build_report

    build_report(list(two_plants), tmp_path / "r.html")
    md = (tmp_path / "r.md").read_text()
    assert "(deterministic simulation, plant paper, " in md and "(deterministic simulation, plant karnopp, " in md
    assert "## 3. Plants compared: " in md and "held equal" in md
    pd_torque = [ln for ln in md.splitlines() if ln.startswith("| PD | peak \\|τ\\| [N m]")]
    assert pd_torque and pd_torque[0].endswith("| +10.0 % |"), pd_torque
    assert "| PDFLU | tight | held: " in md
    # the same plant twice, or scenarios that differ elsewhere: no comparison
    build_report([two_plants[0], two_plants[0]], tmp_path / "s.html")
    assert "Plants compared" not in (tmp_path / "s.md").read_text()


def test_report_compares_only_outputs_that_differ_in_the_plant_alone(two_plants, tmp_path):
    import shutil

    from escooter_cli.report import build_report

    third = tmp_path / "third"
    shutil.copytree(two_plants[1], third)
    sc = yaml.safe_load((third / "scenario.resolved.yaml").read_text())
    sc["initial"]["roll_deg"] = 5.0
    (third / "scenario.resolved.yaml").write_text(yaml.safe_dump(sc, sort_keys=False))
    build_report([two_plants[0], third], tmp_path / "r.html")
    assert "Plants compared" not in (tmp_path / "r.md").read_text()


def test_momentum_wheel_member_is_the_one_body_study_on_the_multibody_plant():
    a = study_dict("momentum_wheel")
    b = study_dict("model_form_momentum_wheel")
    assert b["plant"] == study_dict("model_form")["plant"]
    assert set(a["uncertainty"]["parameters"]) == {"scooter.mass", "scooter.com_height", "initial.roll_deg"}
    assert set(b["uncertainty"]["parameters"]) == {"plant.rear_frame.mass", "plant.rear_frame.com_z",
                                                   "initial.roll_deg"}
    # the same momentum wheel on both plants
    for ca, cb in zip(a["controllers"], b["controllers"]):
        assert cb["actuator"] == ca["actuator"] and ca["actuator"]["type"] == "momentum_wheel"
    for d in (a, b):
        for key in ("plant", "title", "description"):
            d.pop(key, None)
        for key in list(d["uncertainty"]["parameters"]):
            if key != "initial.roll_deg":
                d["uncertainty"]["parameters"].pop(key)
    assert a == b
    sc = load_scenario(STUDIES / "model_form_momentum_wheel.yaml")
    from escooter_cli.uncertainty import make_design, sampled_plants

    masses = [one_body(p).mass for p in sampled_plants(sc, make_design(sc))]
    assert 14.0 <= min(masses) < 14.5 and 23.5 < max(masses) <= 24.0      # the one-body study's 14-24 kg


def test_stability_refuses_a_steer_without_inertia(cli, tmp_path):
    """With the front assembly and wheels merged into the rear frame nothing is steered: the
    free-steer mass matrix is singular, which is one line and exit code 2, not a traceback."""
    out = tmp_path / "st"
    res = cli("stability", STUDIES / "model_form_all_omitted.yaml", "--out", out)
    assert res.exit_code == 2 and "roll-steer mass matrix is singular" in res.stderr, res.output
    assert "Traceback" not in res.output and not out.exists()
    res = cli("stability", STUDIES / "model_form_only_front_assembly.yaml", "--out", out)
    assert res.exit_code == 0 and (out / "eigenvalues.csv").exists()


def test_studies_list_aligns_long_names(cli):
    lines = [ln for ln in cli("studies", "list").stdout.splitlines() if ln.strip()]
    title_columns = {len(ln) - len(ln[len(ln.split()[0]):].lstrip()) for ln in lines}
    assert len(lines) > 20 and len(title_columns) == 1       # every title starts in the same column



def test_sampled_karnopp_inertias_reach_the_runs():
    """The karnopp plant's I_yy sampled per run: each run integrates its own value (the roll
    peaks differ from run to run), and runs.csv shows the value."""
    from escooter_cli.montecarlo import run_montecarlo

    d = _with_uncertainty("model_form_karnopp", {"plant.pitch_inertia": {"distribution": "uniform", "low": 0.9,
                                                                         "high": 1.4}}, 6)
    d["duration"] = 8.0
    d["controllers"] = d["controllers"][:1]
    mc = run_montecarlo(scenario_from_dict(d))
    assert mc.runs["plant.pitch_inertia_kgm2"].between(0.9, 1.4).all()
    assert mc.runs["plant.pitch_inertia_kgm2"].nunique() == 6
    assert mc.runs["theta_max_rad"].nunique() == 6       # (the torque peaks at t = 0, K_p theta(0))


def test_sampled_karnopp_inertias_keep_the_triangle_inequality(cli, tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(_with_uncertainty("model_form_karnopp", {
        "plant.pitch_inertia": {"distribution": "uniform", "low": 1.5, "high": 2.0}})))
    res = cli("validate", path)
    assert res.exit_code == 2 and "plant.pitch_inertia" in res.stderr and "triangle" in res.stderr, res.output
    assert "Traceback" not in res.output

if __name__ == "__main__":      # python -m tests.test_modelform: write the one-at-a-time studies
    for file_name, file_text in omission_study_files().items():
        (STUDIES / file_name).write_text(file_text, encoding="utf-8")
        print(f"wrote {STUDIES / file_name}")


@pytest.fixture(scope="module")
def two_sizings(tmp_path_factory):
    """A torque sizing sweep of the momentum-wheel study on the paper plant, and a copy
    relabelled as the whipple plant with another answer (the report reads files)."""
    import json
    import shutil

    from typer.testing import CliRunner

    from escooter_cli.cli import app

    base = tmp_path_factory.mktemp("sizings")
    d = study_dict("momentum_wheel")
    d["duration"] = 3.0
    path = base / "wheel_short.yaml"
    path.write_text(yaml.safe_dump(d))
    res = CliRunner().invoke(app, ["sweep", "param", str(path), "--controller", "LEAN", "--key",
                                   "controllers.LEAN.actuator.torque_max", "--values", "2,10", "--runs", "8",
                                   "--max-fall-probability", "0.01", "--workers", "1", "--out", str(base / "one")],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    other = base / "other"
    shutil.copytree(base / "one", other)
    sc = yaml.safe_load((other / "scenario.resolved.yaml").read_text())
    sc["plant"] = study_dict("model_form_momentum_wheel")["plant"]
    sc["uncertainty"]["parameters"] = {"plant.rear_frame.mass": {"distribution": "uniform", "low": 9.0, "high": 19.0}}
    (other / "scenario.resolved.yaml").write_text(yaml.safe_dump(sc, sort_keys=False))
    z = pd.read_csv(other / "sizing.csv")
    z["value"] = 7.5
    z.to_csv(other / "sizing.csv", index=False)
    m = json.loads((other / "manifest.json").read_text())
    m["plant"] = "whipple"
    (other / "manifest.json").write_text(json.dumps(m))
    return base / "one", other


def test_report_puts_sizing_answers_side_by_side(two_sizings, tmp_path):
    from escooter_cli.report import build_report

    one = pd.read_csv(two_sizings[0] / "sizing.csv").iloc[0]
    assert bool(one["found"]) and one["value"] != 7.5
    build_report(list(two_sizings), tmp_path / "r.html")
    md = (tmp_path / "r.md").read_text()
    assert "## 3. Sizing compared: controllers.LEAN.actuator.torque_max" in md
    heads = [ln for ln in md.splitlines() if ln.startswith("| controller | paper | whipple |")]
    row = [ln for ln in md.splitlines() if ln.startswith("| LEAN | ")]
    assert heads and row, md
    assert f"| LEAN | {one['value']:g} N m: P(fall) " in row[-1] and "| 7.5 N m: P(fall) " in row[-1]
    assert "of 8 runs, not demonstrated" in row[-1]
    # the same plant twice: no comparison
    build_report([two_sizings[0], two_sizings[0]], tmp_path / "s.html")
    assert "Sizing compared" not in (tmp_path / "s.md").read_text()
