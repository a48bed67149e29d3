"""Names and units of the quantities escooter shows: one table for the report, the figures
and the console.

Each quantity has its name as people read it, with Greek letters (``max |θ|``), the same
name in plain ASCII letters for figure text (``max |theta|``), and the unit it is shown
in (angles in degrees, whatever the unit of the CSV column). :func:`label` joins them:

>>> label("theta_max")
'max |θ| [deg]'
>>> label("tau_peak", ", 95 % quantile", plain=True)
'peak |tau|, 95 % quantile [N m]'
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Quantity:
    """A quantity as it is shown.

    Parameters
    ----------
    text : str
        Its name with Greek letters, for tables and the console (``peak |τ|``).
    plain : str
        The same in ASCII letters, for figures (``peak |tau|``).
    unit : str
        The unit it is shown in (``N m``; angles in ``deg``).
    """

    text: str
    plain: str
    unit: str


QUANTITIES: dict[str, Quantity] = {
    # the two quantities the bounds are on (bounds.csv: quantity)
    "theta": Quantity("|θ|", "|theta|", "deg"),
    "theta_dot": Quantity("|dθ/dt|", "|theta_dot|", "deg/s"),
    # peaks of a run (summary.csv, runs.csv: theta_max_rad, theta_dot_max_rad_s, tau_peak_Nm, tau_rms_Nm)
    "theta_max": Quantity("max |θ|", "max |theta|", "deg"),
    "theta_dot_max": Quantity("max |dθ/dt|", "max |theta_dot|", "deg/s"),
    "tau_peak": Quantity("peak |τ|", "peak |tau|", "N m"),
    "tau_rms": Quantity("RMS τ", "RMS tau", "N m"),
    # gains and the stiffness of the linearised upright loop
    "kp": Quantity("K_p", "K_p", "N m/rad"),
    "kd": Quantity("K_d", "K_d", "N m s/rad"),
    "k_eff": Quantity("K_eff", "K_eff", "N m/rad"),
}


def label(name: str, qualifier: str = "", *, plain: bool = False, unit: bool = True, sep: str = " ") -> str:
    """The label of quantity ``name``: its name, ``qualifier`` appended as given, and its unit.

    Parameters
    ----------
    name : str
        A key of :data:`QUANTITIES` (``theta_max``, ``tau_peak``, ...).
    qualifier : str, optional
        Text that follows the name before the unit (``" after the settle time"``).
    plain : bool, optional
        ASCII letters (figure text) instead of Greek ones.
    unit : bool, optional
        Append the unit in brackets (default) or not.
    sep : str, optional
        What stands between the name and the unit: a space, or a line break in a table head.

    Examples
    --------
    >>> label("theta_max", " q95", sep="\\n")
    'max |θ| q95\\n[deg]'
    >>> label("theta_dot", plain=True, unit=False)
    '|theta_dot|'
    """
    q = QUANTITIES[name]
    text = (q.plain if plain else q.text) + qualifier
    return f"{text}{sep}[{q.unit}]" if unit else text
