"""The registration mechanism shared by path types, laws, actuators and plants, and the
project's families of kinds read through it."""

from __future__ import annotations

import typing

import pytest

from escooter_cli.registry import Registry


def test_entries_keep_order_parts_and_descriptions():
    reg = Registry("widget")
    reg.add("a", "the first", build=len)

    @reg.register("b", "the second", extra=3)
    class B:
        pass

    assert reg.names() == ["a", "b"]
    assert reg["a"].build("xyz") == 3 and reg["a"].description == "the first"
    assert reg["b"].obj is B and reg["b"].extra == 3
    assert "b" in reg and "c" not in reg and len(reg) == 2
    assert [e.name for e in reg] == ["a", "b"]


def test_unknown_and_repeated_names_are_refused_with_the_known_ones():
    reg = Registry("widget")
    reg.add("a", "x")
    with pytest.raises(KeyError, match="unknown widget 'z'; known: a"):
        reg["z"]
    with pytest.raises(ValueError, match="registered twice"):
        reg.add("a", "again")
    with pytest.raises(AttributeError, match="no 'missing'"):
        reg["a"].missing


# ----------------------------------------------------------------------------- unions and literals


def test_union_discriminates_the_registered_models_in_order():
    from typing import Literal

    from pydantic import BaseModel, TypeAdapter, ValidationError

    reg = Registry("shape")

    @reg.register("square", "a square", part="model")
    class Square(BaseModel):
        type: Literal["square"]
        side: float = 1.0

    @reg.register("disc", "a disc", part="model")
    class Disc(BaseModel):
        type: Literal["disc"]
        radius: float = 1.0

    assert reg["disc"].model is Disc
    adapter = TypeAdapter(reg.union())
    assert isinstance(adapter.validate_python({"type": "disc", "radius": 2.0}), Disc)
    assert isinstance(adapter.validate_python({"type": "square"}), Square)
    with pytest.raises(ValidationError, match="'square', 'disc'"):
        adapter.validate_python({"type": "hexagon"})
    assert TypeAdapter(reg.literal()).validate_python("disc") == "disc"
    with pytest.raises(ValidationError):
        TypeAdapter(reg.literal()).validate_python("hexagon")


def test_a_model_whose_tag_is_not_its_name_is_refused():
    from typing import Literal

    from pydantic import BaseModel

    reg = Registry("shape")

    @reg.register("square", "a square", part="model")
    class Oblong(BaseModel):
        type: Literal["oblong"]

    with pytest.raises(TypeError, match=r"'square': Oblong.type must be Literal\['square'\]"):
        reg.union()
    bare = Registry("x")
    bare.add("a", "b")
    with pytest.raises(TypeError, match="'a' has no 'model'"):
        bare.union()
    with pytest.raises(ValueError, match="no shape is registered"):
        Registry("shape").literal()


# ----------------------------------------------------------------------------- the project's families


def test_the_scenario_takes_its_kinds_from_the_registries():
    """Nothing else lists the kinds: the scenario's unions are exactly the registered models,
    in registration order, and the reference lists them in that order."""
    from escooter_cli import scenario as sc
    from escooter_cli.inputs import PATHS, SPEEDS, STEERING

    for union, reg in ((sc.Path_, PATHS), (sc.Speed, SPEEDS), (sc.Steering, STEERING)):
        members = typing.get_args(typing.get_args(union)[0])
        assert members == tuple(e.model for e in reg)
        assert [typing.get_args(m.model_fields["type"].annotation)[0] for m in members] == reg.names()
    text = sc.schema_reference()
    assert f"`inputs.path` | mapping with type: {', '.join(PATHS.names())} |" in text
    assert f"`inputs.speed` | mapping with type: {', '.join(SPEEDS.names())} |" in text
    assert f"`inputs.steering` | mapping with type: {', '.join(STEERING.names())} |" in text


#: a scenario section of every registered kind, with what the report says of it
EXAMPLES = {
    "path": {
        "lemniscate": ({"a": 7.5}, "a lemniscate of Bernoulli of half-width a = 7.5 m"),
        "circle": ({"radius": 4.0, "direction": "right"}, "a circle of radius 4 m to the right"),
        "straight": ({"heading_deg": 12.5}, "a straight line, starting at a heading of 12.5°"),
        "lane_change": ({"offset": -3.5, "length": 25.0, "start": 0.0},
                        "a lane change of 3.5 m to the right over 25 m, after 0 m of straight road"),
        "waypoints": ({"x_m": [0, 5, 10, 15, 20, 25.0], "y_m": [0, 1, 0, -1, 0, 1.0], "closed": True},
                      "a smoothed spline through 6 waypoints (a closed loop)"),
    },
    "speed": {
        "constant": ({"speed": 4.25}, "a constant speed of 4.25 m/s"),
        "sinusoid": ({}, "the sinusoidal speed v(t) = 2.5 + 2.5 sin(0.5 rad/s · t + 270°) m/s, between 0 and 5 m/s"),
        "trapezoid": ({"start_speed": 4.0, "brake_time": 5.0},
                      "a speed of 4 m/s (acceleration up to 1 m/s²), braking from t = 5 s at up to 1 m/s² to 0 m/s"),
        "table": ({"time_s": [0, 10, 20, 30.0], "speed_m_s": [1, 2, 3.5, 2.0]},
                  "a speed from a table of 4 samples between 1 and 3.5 m/s"),
    },
    "steering": {
        "constant": ({"angle_deg": -3.0}, "a constant steering angle of −3°"),
        "step": ({}, "a smooth step of the steering angle to 5° at t = 1 s (over 0.5 s)"),
        "ramp": ({}, "a steering ramp to 5° between t = 1 s and 5 s"),
        "sine": ({"phase_deg": 90.0, "offset_deg": 1.0},
                 "a sinusoidal steering angle of amplitude 5° at 0.2 Hz about 1° (phase 90°)"),
        "triangle": ({}, "a triangle-wave steering angle of amplitude 5° and period 4 s"),
        "chirp": ({}, "a steering chirp of amplitude 3° from 0.05 Hz to 1 Hz over 30 s"),
        "table": ({"time_s": [0, 10, 20, 30.0], "steering_deg": [0, 2, -1.5, 0.0]},
                  "a steering angle from a table of 4 samples between −1.5° and 2°"),
    },
}


@pytest.mark.parametrize("family", ["path", "speed", "steering"])
def test_every_registered_kind_validates_builds_and_is_described(family):
    """A kind's model, implementation and words are found through its registry alone."""
    import numpy as np

    from escooter_cli import inputs as ip
    from escooter_cli import scenario as sc
    from escooter_cli.report import scenario_text

    reg = {"path": ip.PATHS, "speed": ip.SPEEDS, "steering": ip.STEERING}[family]
    make = {"path": ip.make_path, "speed": ip.make_speed, "steering": ip.make_steering}[family]
    base = {"path": ip.Path, "speed": ip.SpeedProfile, "steering": ip.SteeringProfile}[family]
    describe = getattr(scenario_text, f"describe_{family}")
    assert set(EXAMPLES[family]) <= set(reg.names())
    for name, (fields, words) in EXAMPLES[family].items():
        data = {"type": name, **fields}
        other = {"speed": {"type": "constant"}} if family != "speed" else {"path": {"type": "straight"}}
        inputs = sc.Inputs.model_validate({family: data, **other})
        spec = getattr(inputs, family)
        assert isinstance(spec, reg[name].model)
        impl = make(spec)
        assert isinstance(impl, base)
        if family == "path":
            kappa, _ = impl.curvature(np.array([0.5]))
        else:
            kappa, _ = impl.evaluate(np.array([0.5]))
        assert np.all(np.isfinite(kappa))
        resolved = spec.model_dump(mode="json")  # as the report reads it from scenario.resolved.yaml
        assert describe(resolved) == words


def test_unknown_kinds_are_described_as_such():
    from escooter_cli.report.scenario_text import describe_path, describe_speed, describe_steering

    assert describe_path({"type": "spiral"}) == "a path of type 'spiral'"
    assert describe_speed({"type": ["x"]}) == "a speed profile of type ['x']"
    assert describe_steering("x") == "a steering input of type None"


def test_laws_and_actuators_map_to_engine_codes_and_words():
    from escooter_cli import engine
    from escooter_cli import scenario as sc
    from escooter_cli.control import ACTUATORS, LAWS, applies_to
    from escooter_cli.report.formatting import LAW

    for reg in (LAWS, ACTUATORS):
        codes = [getattr(engine, e.engine_code) for e in reg]
        assert len(set(codes)) == len(codes)
    assert LAW == {"pd": "PD", "pd_fl": "FL-PD"}
    assert typing.get_args(sc.Controller.model_fields["law"].annotation) == tuple(LAWS.names())
    assert typing.get_args(sc.Actuator.model_fields["type"].annotation) == tuple(ACTUATORS.names())
    assert applies_to("torque_max") == "saturated: required; lag, momentum_wheel: optional"
    assert applies_to("time_constant") == "lag: required"
    # the keys that apply to each actuator type are the registry's
    for a in ACTUATORS:
        for key in sc.Actuator.model_fields:
            if key == "type":
                continue
            # a value each key allows: a mapping for the motor's curve, a fraction for the efficiency
            value = {"motor": {"stall_torque": 1.0, "no_load_speed_rpm": 100.0}, "efficiency": 0.5}.get(key, 5.0)
            data = {"type": a.name, key: value, **{k: 1.0 for k in a.required if k != key}}
            if key in a.keys:
                got = getattr(sc.Actuator.model_validate(data), key)
                assert (got.model_dump(exclude_defaults=True) if key == "motor" else got) == value
            else:
                with pytest.raises(ValueError, match=f"{key} do\\(es\\) not apply to an actuator of type {a.name}"):
                    sc.Actuator.model_validate(data)
        for key in a.required:
            with pytest.raises(ValueError, match=f"an actuator of type {a.name} needs {key}"):
                sc.Actuator.model_validate({"type": a.name})


def test_the_parameter_rows_carry_the_registered_engine_codes():
    from escooter_cli import engine
    from escooter_cli.control import ACTUATORS, LAWS
    from escooter_cli.scenario import scenario_from_dict
    from escooter_cli.simulation import build_params

    extra = {"saturated": {"torque_max": 5.0}, "lag": {"time_constant": 0.02}, "momentum_wheel": {"inertia": 0.01}}
    ctrls = [{"name": f"C{i}", "law": law.name, "actuator": {"type": act.name, **extra.get(act.name, {})}}
             for i, (law, act) in enumerate((law, act) for law in LAWS for act in ACTUATORS)]
    sc = scenario_from_dict({"inputs": {"path": {"type": "circle"}, "speed": {"type": "constant"}},
                             "controllers": ctrls})
    for c in sc.controllers:
        row = build_params(sc, c, True)[0]
        assert row[engine.P["law"]] == getattr(engine, LAWS[c.law].engine_code)
        assert row[engine.P["actuator"]] == getattr(engine, ACTUATORS[c.actuator.type].engine_code)


def test_every_subpackage_is_shipped():
    """The kinds live in subpackages (escooter_cli.inputs); a wheel must carry each of them."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / "pyproject.toml").is_file():
        pytest.skip("not run from a source checkout")
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(root).parts) for p in (root / "escooter_cli").rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)
