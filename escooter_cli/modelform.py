"""The model-form gap: one scooter as three plants, and what the one-body model leaves out.

Three helpers of the model-form study (README, "The model-form gap"):

* :func:`one_body` lumps a ``whipple`` plant, upright and steered straight, into the one
  rigid body of the paper's model: total mass, centre of mass, and the central inertias
  that the ``scooter`` section (I_theta, the roll moment about the centre of mass) and the
  ``karnopp`` plant (I_yy, I_zz) take. The roll inertia about the contact line is
  M = I_theta + m h^2 (docs/model.md, section 3), the first entry of the Whipple mass
  matrix (Meijaard et al. 2007, T_xx).
* :func:`omit` makes the multibody plant forget what the paper's model omits: trail,
  steer-axis tilt, the front assembly as a body of its own, the wheels' inertia. The
  total mass, centre of mass and roll inertia are kept, so every variant is the same
  scooter to the one-body model: the front assembly is merged into the rear frame, the
  wheels are merged into the rear frame (mass and inertia at their axles, which are points
  of the rear frame once the steer axis passes through the front axle).
  :func:`omission_variants` gives the one-at-a-time table: every omission applied, then
  each switched on alone, then the full plant.
* :func:`plant_comparison` puts the measured peaks and torques of one study run on
  several plants side by side.

Numerics only (numpy, pandas); the scenario models come from :mod:`escooter_cli.plants.params`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plants.params import Body, Inertia, WhipplePlant, Wheel

#: the omissions of the paper's one-body model that a whipple plant can switch, in table order
OMISSIONS = {
    "trail": "trail (the front contact behind the steer axis' ground point)",
    "steer_tilt": "steer-axis tilt",
    "front_assembly": "front-assembly mass and inertia (a body of its own, steered)",
    "wheel_inertia": "wheel inertia (spin and diameter moments: gyroscopic terms)",
    "body_inertia": "the body's inertia terms of the yaw-roll coupling (I_xz, I_yy - I_zz)",
}


def _tensor(i: Inertia) -> np.ndarray:
    return np.array([[i.xx, 0.0, i.xz], [0.0, i.yy, 0.0], [i.xz, 0.0, i.zz]])


def _parts(plant: WhipplePlant):
    """(mass [kg], position (x, y, z) [m], central tensor [kg m^2]) of the four bodies,
    upright and steered straight (benchmark axes: x forward, z down, origin the rear contact)."""
    rw, fw, b, h = plant.rear_wheel, plant.front_wheel, plant.rear_frame, plant.front_assembly
    return [
        (rw.mass, np.array([0.0, 0.0, -rw.radius]), np.diag([rw.inertia_xx, rw.inertia_yy, rw.inertia_xx])),
        (b.mass, np.array([b.com_x, 0.0, b.com_z]), _tensor(b.inertia)),
        (h.mass, np.array([h.com_x, 0.0, h.com_z]), _tensor(h.inertia)),
        (fw.mass, np.array([plant.wheelbase, 0.0, -fw.radius]), np.diag([fw.inertia_xx, fw.inertia_yy,
                                                                          fw.inertia_xx])),
    ]


def _combine(parts):
    """Total mass, centre of mass and central inertia tensor of rigidly joined parts
    (parallel-axis theorem, I_c = sum I_i + m_i (|d|^2 E - d d^T), d from the total COM)."""
    m = sum(p[0] for p in parts)
    if m == 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    x = sum(p[0] * p[1] for p in parts) / m
    tensor = np.zeros((3, 3))
    for mi, xi, ti in parts:
        d = xi - x
        tensor += ti + mi * (d @ d * np.eye(3) - np.outer(d, d))
    return m, x, tensor


@dataclass(frozen=True)
class OneBody:
    """A whipple plant seen as one rigid body (upright, steered straight).

    Attributes
    ----------
    mass [kg], com_distance [m] (ahead of the rear contact), com_height [m] (above the ground)
    roll_inertia [kg m^2] : I_theta, about the forward axis through the centre of mass
    pitch_inertia, yaw_inertia [kg m^2] : I_yy and I_zz about the centre of mass
    product_xz [kg m^2] : the tensor element I_xz about the centre of mass (-integral x z dm,
        benchmark axes), which the one-body models leave out
    contact_roll_inertia [kg m^2] : about the contact line, I_theta + m h^2 (the paper's M)
    """

    mass: float
    com_distance: float
    com_height: float
    roll_inertia: float
    pitch_inertia: float
    yaw_inertia: float
    product_xz: float
    contact_roll_inertia: float

    def scooter(self, wheelbase: float) -> dict:
        """The ``scooter`` section of the paper's model for this body."""
        return {"mass": self.mass, "com_height": self.com_height, "com_distance": self.com_distance,
                "roll_inertia": self.roll_inertia, "wheelbase": wheelbase}


def one_body(plant: WhipplePlant) -> OneBody:
    """The one rigid body of a whipple plant: total mass, centre of mass, central inertias."""
    m, x, t = _combine(_parts(plant))
    return OneBody(mass=m, com_distance=float(x[0]), com_height=float(-x[2]), roll_inertia=float(t[0, 0]),
                   pitch_inertia=float(t[1, 1]), yaw_inertia=float(t[2, 2]), product_xz=float(t[0, 2]),
                   contact_roll_inertia=float(t[0, 0] + m * x[2] ** 2))


def _body(m, x, t) -> Body:
    if m == 0:
        return Body(mass=0.0, com_x=0.0, com_z=0.0)
    return Body(mass=m, com_x=float(x[0]), com_z=float(min(x[2], 0.0)),
                inertia=Inertia(xx=float(t[0, 0]), yy=float(t[1, 1]), zz=float(t[2, 2]), xz=float(t[0, 2])))


def omit(plant: WhipplePlant, omissions) -> WhipplePlant:
    """The plant without the named omissions' effects (keys of :data:`OMISSIONS`), the same
    scooter to the one-body model (total mass, centre of mass and I_theta unchanged; the
    whole inertia tensor too, but for ``body_inertia``).

    * ``trail``: trail 0 (the wheelbase kept);
    * ``steer_tilt``: a vertical steer axis;
    * ``front_assembly``: the front assembly merged into the rear frame (massless front assembly);
    * ``wheel_inertia``: the wheels merged into the rear frame, mass and inertia at their
      axles (massless wheels of the same radius: no spin, no gyroscopic terms, the front
      wheel's mass no longer steered);
    * ``body_inertia``: the rear frame's product I_xz set to zero and its I_yy, I_zz to their
      mean (no Karnopp term). With the other omissions applied the rear frame is the whole
      scooter, which then has exactly the paper's one-body equation. This one changes the
      inertia tensor, but not what the one-body model knows of it (mass, centre of mass,
      I_theta).
    """
    unknown = set(omissions) - set(OMISSIONS)
    if unknown:
        raise ValueError(f"unknown omissions {sorted(unknown)}; known: {', '.join(OMISSIONS)}")
    upd: dict = {}
    rear = list(_parts(plant)[1:2])
    if "trail" in omissions:
        upd["trail"] = 0.0
    if "steer_tilt" in omissions:
        upd["steer_axis_tilt_deg"] = 0.0
    if "front_assembly" in omissions:
        h = plant.front_assembly
        rear.append((h.mass, np.array([h.com_x, 0.0, h.com_z]), _tensor(h.inertia)))
        upd["front_assembly"] = Body(mass=0.0, com_x=0.0, com_z=0.0)
    if "wheel_inertia" in omissions:
        for key, wheel, x in (("rear_wheel", plant.rear_wheel, 0.0), ("front_wheel", plant.front_wheel,
                                                                     plant.wheelbase)):
            rear.append((wheel.mass, np.array([x, 0.0, -wheel.radius]),
                         np.diag([wheel.inertia_xx, wheel.inertia_yy, wheel.inertia_xx])))
            upd[key] = Wheel(radius=wheel.radius, mass=0.0, inertia_xx=0.0, inertia_yy=0.0)
    m, x, t = _combine(rear)
    if "body_inertia" in omissions:
        # the one-body model has no product I_xz and, in the paper's, no I_yy - I_zz term
        t[0, 2] = t[2, 0] = 0.0
        t[1, 1] = t[2, 2] = 0.5 * (t[1, 1] + t[2, 2])
    upd["rear_frame"] = _body(m, x, t)
    data = plant.model_dump()
    for k, v in upd.items():
        data[k] = v.model_dump() if hasattr(v, "model_dump") else v
    return WhipplePlant.model_validate(data)


def omission_variants(plant: WhipplePlant) -> list[tuple[str, str, WhipplePlant]]:
    """The one-at-a-time table's plants: (name, description, plant).

    ``all_omitted`` (every omission applied: the one-body scooter in multibody form, whose
    linearised roll equation is exactly the paper's), then
    ``only_<omission>`` for each omission switched on alone, then ``full`` (the plant itself).
    """
    every = list(OMISSIONS)
    out = [("all_omitted", "every omission of the one-body model applied", omit(plant, every))]
    for name, words in OMISSIONS.items():
        out.append((f"only_{name}", f"{words} alone", omit(plant, [o for o in every if o != name])))
    out.append(("full", "the full multibody plant", plant))
    return out


# ----------------------------------------------------------------------------- side by side

#: the columns of summary.csv compared across plants, and the label of each
COMPARED = (("theta_max_deg", "max |θ| after t_s [deg]"), ("theta_dot_max_rad_s", "max |θ̇| after t_s [rad/s]"),
            ("tau_peak_Nm", "peak |τ| [N m]"), ("tau_rms_Nm", "RMS τ [N m]"))
#: further columns compared when every table has them: the steer servo's torque of a multibody plant
STEER_TORQUE_PREFIX = "steer_torque"


def plant_comparison(summaries: dict[str, "object"], reference: str | None = None):
    """The measured peaks and torques of one study on several plants, side by side.

    Parameters
    ----------
    summaries : label -> summary table (``summary.csv`` as a DataFrame) of one output; the
        label names the plant (and variant) of the output
    reference : the label the others are compared with (default: the first)

    Returns
    -------
    DataFrame, one row per controller and compared quantity present in every table (the
    peaks of :data:`COMPARED` and any ``steer_torque*_Nm`` column, the torque the steer servo
    supplies on a multibody plant), with a column per label and, for each other label, its
    change from the reference in per cent.
    """
    import pandas as pd

    labels = list(summaries)
    if not labels:
        return pd.DataFrame()
    ref = reference or labels[0]
    tables = {k: v.set_index("controller") for k, v in summaries.items()}
    controllers = [c for c in tables[ref].index if all(c in t.index for t in tables.values())]
    # a steer servo's torque exists on a multibody plant only: shown where any output has it,
    # blank (nan) for the one-body plants, which have no steer to hold
    steer_cols = dict.fromkeys(c for t in tables.values() for c in t.columns
                               if c.startswith(STEER_TORQUE_PREFIX) and c.endswith("_Nm"))
    steer = [(c, f"{c.removesuffix('_Nm').replace('_', ' ')} [N m] (steer servo)") for c in steer_cols]
    rows = []
    for c in controllers:
        for col, label in COMPARED + tuple(steer):
            if col not in steer_cols and not all(col in t.columns for t in tables.values()):
                continue
            row = {"controller": c, "quantity": label}
            base = float(tables[ref].loc[c, col]) if col in tables[ref].columns else math.nan
            for k in labels:
                val = float(tables[k].loc[c, col]) if col in tables[k].columns else math.nan
                row[k] = val
                if k != ref:
                    row[f"{k} vs {ref} [%]"] = (100.0 * (val - base) / abs(base)
                                                if base != 0 and math.isfinite(base) and math.isfinite(val)
                                                else math.nan)
            rows.append(row)
    return pd.DataFrame(rows)


def omission_scenarios(data: dict) -> list[tuple[str, dict]]:
    """The one-at-a-time studies of a scenario (a dict, as read from its YAML file) with a
    whipple plant: (name, scenario dict) for each of :func:`omission_variants`, but ``full``
    (the scenario itself). Everything but ``plant``, ``title`` and ``description`` is kept,
    so the path, speeds, controllers and estimates are those of the scenario."""
    plant = WhipplePlant.model_validate(data["plant"])
    out = []
    for name, words, variant in omission_variants(plant):
        if name == "full":
            continue
        d = dict(data)
        d["title"] = f"{data.get('title', '')}: {name.replace('_', ' ')}".strip(": ")
        d["description"] = (f"One-at-a-time table of the model-form gap: {words}. The plant of "
                            f"{data.get('title', 'the scenario')} with the same total mass, centre of mass "
                            f"and roll inertia; path, speeds and controllers unchanged.")
        d["plant"] = variant.model_dump()
        out.append((name, d))
    return out
