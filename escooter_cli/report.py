"""Study reports: one self-contained HTML file (and a Markdown twin) of study outputs.

``escooter report DIR [DIR ...] --out FILE.html`` reads the output directories written by
``escooter simulate`` (deterministic or Monte Carlo) and ``escooter sweep`` and writes

* ``FILE.html``: works offline. Figures are embedded as ``data:`` URIs, the CSS is inline,
  a Content-Security-Policy forbids loading anything from elsewhere, and the only script
  is a few inline lines that count the loaded images (for automated checks);
* ``FILE.md`` beside it, with the same text and tables, and its figures copied into
  ``FILE_files/`` (links relative to the Markdown file).

Everything the report says about a study comes from that study's files: ``manifest.json``
(provenance: command, versions, seed, hashes), ``scenario.resolved.yaml`` (the scenario,
every default explicit) and the CSV tables and figures the manifest lists. Nothing is
recomputed from the model and nothing is guessed; what a directory lacks is left out.

The report is built in memory first. A directory that is not a study output, a missing or
unreadable file, or a manifest of a newer format raises :class:`OutputError` naming the
directory and file, before anything is written; the files are then written to temporary
siblings and renamed into place, so a failure leaves no partial report behind.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
import os
import re
import shutil
import struct
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable
from urllib.parse import quote

import pandas as pd
import yaml

from . import __version__
from .errors import OutputError
from .outputs import FORMAT_VERSION, MANIFEST, TOOL, Staging, check_path

DEG = math.pi / 180.0
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
DASH = "—"

# ============================================================================ numbers


def _float(x: Any) -> float | None:
    """x as a finite-or-not float, or None when it is missing or not a number."""
    if x is None or isinstance(x, bool):
        return float(x) if isinstance(x, bool) else None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v


_SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def fnum(x: Any, sig: int = 4) -> str:
    """A number rounded to about ``sig`` significant digits, for people.

    Trailing zeros are dropped, very small or large magnitudes use ``a × 10ⁿ``, a missing
    value is a dash.
    """
    v = _float(x)
    if v is None or math.isnan(v):
        return DASH
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if v == 0:
        return "0"
    a = abs(v)
    if a < 1e-3 or a >= 1e6:
        mant, exp = f"{v:.{max(sig - 1, 0)}e}".split("e")
        if "." in mant:
            mant = mant.rstrip("0").rstrip(".")
        return f"{mant} × 10{str(int(exp)).translate(_SUP)}".replace("-", "−")
    decimals = max(0, sig - 1 - math.floor(math.log10(a)))
    s = f"{v:.{decimals}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return s.replace("-", "−")


def fdeg(rad: Any, sig: int = 4) -> str:
    """An angle (or rate) given in radians, shown in degrees (no unit)."""
    v = _float(rad)
    return DASH if v is None else fnum(v / DEG, sig)


def fpct(p: Any, sig: int = 3) -> str:
    v = _float(p)
    if v is None or math.isnan(v):
        return DASH
    return f"{fnum(100.0 * v, sig)} %"


def fint(x: Any) -> str:
    v = _float(x)
    if v is None or math.isnan(v):
        return DASH
    if math.isfinite(v) and v == int(v):
        return f"{int(v):,}".replace(",", " ")
    return fnum(v)


def as_bool(x: Any) -> bool | None:
    """A CSV boolean (True/False, 1/0, true/false) or None when missing."""
    if x is None:
        return None
    if isinstance(x, bool):
        return x
    if isinstance(x, (int, float)):
        return None if isinstance(x, float) and math.isnan(x) else bool(x)
    try:
        if pd.isna(x):
            return None
    except (TypeError, ValueError):
        pass
    s = str(x).strip().lower()
    if s in ("true", "1", "yes"):
        return True
    if s in ("false", "0", "no"):
        return False
    return None


def fdate(text: Any) -> str:
    if not text:
        return DASH
    try:
        d = datetime.fromisoformat(str(text))
    except ValueError:
        return str(text)
    if d.tzinfo is not None:
        d = d.astimezone(timezone.utc)
        return d.strftime("%Y-%m-%d %H:%M:%S UTC")
    return d.strftime("%Y-%m-%d %H:%M:%S")


# ============================================================================ document model


@dataclass
class Code:
    text: str


@dataclass
class Strong:
    text: str


@dataclass
class Link:
    text: str
    anchor: str


@dataclass
class Br:
    """A line break inside a table cell."""


@dataclass
class Tag:
    """Bold text coloured by ``cls`` (ok, bad, warn, na) in HTML; bold in Markdown."""

    text: str
    cls: str = ""


Inline = str | Code | Strong | Link | Br | Tag


@dataclass
class Cell:
    """A table cell; ``cls`` (ok, bad, warn, na) colours it in HTML and bolds bad ones in Markdown."""

    parts: list[Inline]
    cls: str = ""
    num: bool = False


@dataclass
class Heading:
    level: int
    text: str
    anchor: str


@dataclass
class Para:
    parts: list[Inline]
    cls: str = ""


@dataclass
class Bullets:
    items: list[list[Inline]]
    cls: str = ""


@dataclass
class Table:
    headers: list[str]
    rows: list[list[Cell]]
    caption: str = ""
    notes: list[list[Inline]] = field(default_factory=list)
    number: int = 0


@dataclass
class Figure:
    path: Path
    caption: str
    alt: str
    width: int = 0
    height: int = 0
    number: int = 0
    md_name: str = ""


@dataclass
class Details:
    summary: str
    blocks: list


@dataclass
class Pre:
    text: str


def cell(value: Any, cls: str = "", num: bool | None = None) -> Cell:
    if isinstance(value, Cell):
        return value
    if isinstance(value, list):
        return Cell(value, cls, bool(num))
    if isinstance(value, (Code, Strong, Link, Tag)):
        return Cell([value], cls, bool(num))
    text = str(value)
    if num is None:
        num = bool(re.fullmatch(r"[−\-+]?[\d\s.,]+( × 10[⁻⁰¹²³⁴⁵⁶⁷⁸⁹]+)?( ?%)?|—", text))
    return Cell([text], cls, num)


def row(*values: Any) -> list[Cell]:
    return [cell(v) for v in values]


def P(*parts: Inline, cls: str = "") -> Para:
    return Para(list(parts), cls)


# ============================================================================ reading study outputs


@dataclass
class Study:
    path: Path
    manifest: dict
    kind: str  # deterministic | montecarlo | sweep
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    scenario: dict | None = None
    texts: dict[str, str] = field(default_factory=dict)
    images: dict[str, tuple[Path, int, int]] = field(default_factory=dict)

    @property
    def title(self) -> str:
        if self.scenario and str(self.scenario.get("title") or "").strip():
            return str(self.scenario["title"]).strip()
        return self.path.name

    def table(self, name: str) -> pd.DataFrame | None:
        return self.tables.get(name)


REQUIRED_COLUMNS: dict[str, tuple[str, ...]] = {
    "summary.csv": ("controller", "theta_max_rad", "theta_dot_max_rad_s", "tau_peak_Nm"),
    "bounds.csv": ("controller", "quantity", "family", "supremum", "bound", "measured"),
    "warnings.csv": ("kind", "controller", "message"),
    "mc_summary.csv": ("controller", "metric", "kind", "n", "mean"),
    "sensitivity.csv": ("controller", "output", "input", "spearman"),
    "runs.csv": ("run", "controller", "theta_max_rad"),
    "sweep.csv": ("point", "controller", "upright_stable", "theta_max_q95_rad", "tau_peak_q95_Nm", "fall_rate"),
    "recommended.csv": ("controller", "found"),
    "sizing.csv": ("controller", "found"),
}
NUMERIC_COLUMNS: dict[str, tuple[str, ...]] = {
    "summary.csv": ("theta_max_rad", "theta_dot_max_rad_s", "tau_peak_Nm"),
    "bounds.csv": ("bound", "measured"),
    "mc_summary.csv": ("n", "mean"),
    "sensitivity.csv": ("spearman",),
    "runs.csv": ("run", "theta_max_rad"),
    "sweep.csv": ("point", "theta_max_q95_rad", "tau_peak_q95_Nm", "fall_rate"),
}
NONEMPTY = {"summary.csv", "bounds.csv", "mc_summary.csv", "runs.csv", "sweep.csv"}
TABLES = {
    "deterministic": ("summary.csv", "bounds.csv", "warnings.csv"),
    "montecarlo": ("summary.csv", "bounds.csv", "warnings.csv", "mc_summary.csv", "sensitivity.csv", "runs.csv"),
    "sweep": ("sweep.csv", "recommended.csv"),
}
NOTES = {"montecarlo": "mc_notes.txt", "sweep": "sweep_notes.txt"}
SKIP_TABLES = {"timeseries.csv"}  # large; its content is in the figures
KNOWN_TABLES = {n for names in TABLES.values() for n in names} | {"sizing.csv"} | SKIP_TABLES


def _fail(where: Path | str, why: str) -> OutputError:
    """An OutputError of one line: ``<directory or file>: <what is wrong>``."""
    return OutputError(f"{where}: {' '.join(str(why).split())}")


def _read_manifest(d: Path) -> dict:
    p = d / MANIFEST
    if not d.exists():
        raise _fail(d, "no such directory")
    if not d.is_dir():
        raise _fail(d, "not a directory (give the output directory of escooter simulate or sweep)")
    if not p.is_file():
        raise _fail(d, f"not an escooter study output (no {MANIFEST})")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(p, f"cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    except ValueError as exc:
        raise _fail(p, f"is not valid JSON ({exc}); not a readable escooter study output") from None
    if not isinstance(data, dict) or data.get("tool") != TOOL:
        tool = data.get("tool") if isinstance(data, dict) else None
        raise _fail(p, f"not written by escooter (tool: {tool!r}); not an escooter study output")
    fv = data.get("format_version")
    if isinstance(fv, bool) or not isinstance(fv, int):
        raise _fail(p, f"format_version {fv!r} is not an integer; cannot tell how to read this output")
    if fv > FORMAT_VERSION:
        raise _fail(p, f"format_version {fv} is newer than this escooter supports ({FORMAT_VERSION}); "
                       f"upgrade escooter (this is {__version__}) to report it")
    if fv < 1:
        raise _fail(p, f"format_version {fv} is not supported (this escooter reads 1 to {FORMAT_VERSION})")
    files = data.get("files")
    if files is not None and (not isinstance(files, list) or not all(isinstance(f, str) for f in files)):
        raise _fail(p, "files is not a list of file names")
    outside = [f for f in files or [] if f in ("", ".", "..") or "/" in f or "\\" in f]
    if outside:
        raise _fail(p, f"files names {outside[0]!r}, not a file of this directory")
    return data


def _study_kind(d: Path, m: dict) -> str:
    kind, mode = m.get("kind"), m.get("mode")
    if kind == "simulate" and mode in ("deterministic", "montecarlo"):
        return str(mode)
    if kind == "simulate" and mode is None:
        return "deterministic"
    if kind == "sweep":
        return "sweep"
    raise _fail(d / MANIFEST, f"kind {kind!r}, mode {mode!r}: not a study this escooter can report "
                              f"(simulate, deterministic or Monte Carlo, and sweep)")


def _check_csv_shape(p: Path, text: str) -> None:
    """Every row has the header's number of fields and the file ends with a line break:
    a table cut short (disk full, interrupted copy) is refused rather than read with holes."""
    if not text.endswith("\n"):
        raise _fail(p, "corrupt CSV: the last line is incomplete (the file was cut short)")
    try:
        rows = csv.reader(io.StringIO(text))
        header = next(rows)
        for lineno, r in enumerate(rows, start=2):
            if r and len(r) != len(header):
                raise _fail(p, f"corrupt CSV: line {lineno} has {len(r)} fields, the header {len(header)}")
    except csv.Error as exc:
        raise _fail(p, f"corrupt CSV ({exc})") from None


def _read_csv(d: Path, name: str) -> pd.DataFrame:
    p = d / name
    if not p.is_file():
        raise _fail(p, "missing (every study output of this kind has it); the directory is incomplete")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise _fail(p, "corrupt CSV (not UTF-8 text)") from None
    except OSError as exc:
        raise _fail(p, f"cannot be read ({exc.strerror or exc})") from None
    if not text.strip():
        raise _fail(p, "empty file; not a CSV table written by escooter")
    _check_csv_shape(p, text)
    try:
        frame = pd.read_csv(io.StringIO(text))
    except pd.errors.EmptyDataError:
        raise _fail(p, "empty file; not a CSV table written by escooter") from None
    except (pd.errors.ParserError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise _fail(p, f"corrupt CSV ({first})") from None
    missing = [c for c in REQUIRED_COLUMNS.get(name, ()) if c not in frame.columns]
    if missing:
        raise _fail(p, f"corrupt or not written by escooter: missing column(s) {', '.join(missing)}")
    if name in NONEMPTY and frame.empty:
        raise _fail(p, "has no rows")
    for c in NUMERIC_COLUMNS.get(name, ()):
        if not pd.api.types.is_numeric_dtype(frame[c]) or pd.api.types.is_bool_dtype(frame[c]):
            bad = pd.to_numeric(frame[c], errors="coerce").isna() & frame[c].notna()
            if bad.any():
                i = int(bad.to_numpy().nonzero()[0][0])
                raise _fail(p, f"corrupt: column {c} holds {frame[c].iloc[i]!r} on line {i + 2}, not a number")
            frame[c] = pd.to_numeric(frame[c], errors="coerce")
    if "controller" in frame.columns:
        if frame["controller"].isna().any():
            i = int(frame["controller"].isna().to_numpy().nonzero()[0][0])
            raise _fail(p, f"corrupt: line {i + 2} has no controller")
        frame["controller"] = frame["controller"].astype(str)
    return frame


def _png_size(p: Path) -> tuple[int, int]:
    try:
        with p.open("rb") as fh:
            head = fh.read(24)
    except OSError as exc:
        raise _fail(p, f"cannot be read ({exc.strerror or exc})") from None
    if len(head) < 24 or not head.startswith(PNG_MAGIC) or head[12:16] != b"IHDR":
        raise _fail(p, "not a PNG image (corrupt figure)")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def load_study(d: Path) -> Study:
    """Read and check one output directory; raise OutputError naming what is wrong."""
    d = Path(d)
    m = _read_manifest(d)
    kind = _study_kind(d, m)
    st = Study(d, m, kind)
    listed = m.get("files")
    if listed is not None:
        missing = [f for f in listed if not (d / f).is_file()]
        if missing:
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise _fail(d, f"{', '.join(missing[:3])}{more} listed in {MANIFEST} but missing; the directory is "
                           f"incomplete")
    for name in TABLES[kind]:
        st.tables[name] = _read_csv(d, name)
    for name in listed or []:
        # optional tables (sizing.csv) and ones added by newer engines: read when listed
        if name.lower().endswith(".csv") and name not in st.tables and name not in SKIP_TABLES:
            st.tables[name] = _read_csv(d, name)
    p = d / "scenario.resolved.yaml"
    if p.is_file():
        try:
            data = yaml.safe_load(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise _fail(p, f"unreadable ({first})") from None
        if not isinstance(data, dict):
            raise _fail(p, "not a scenario (expected a mapping)")
        st.scenario = data
    else:
        raise _fail(p, "missing (every study output has it); the directory is incomplete")
    note = NOTES.get(kind)
    if note and (d / note).is_file():
        try:
            st.texts[note] = (d / note).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise _fail(d / note, f"unreadable ({exc})") from None
    names = listed if listed is not None else sorted(x.name for x in d.iterdir() if x.is_file())
    for name in names:
        if name.lower().endswith(".png"):
            w, h = _png_size(d / name)
            st.images[name] = (d / name, w, h)
    return st


# ============================================================================ labels


LAW = {"pd": "PD", "pd_fl": "FL-PD"}
FAMILY = {"paper": "paper", "l1": "L1 worst case", "tight": "tight"}
FAMILY_LONG = {
    "paper": "the paper's Theorem 1 (|θ|) and Lemma 1 (|dθ/dt|)",
    "l1": "the L1 worst-case bound",
    "tight": "the tight fixed-point bound",
}
QUANTITY = {"theta": "|θ|", "theta_dot": "|dθ/dt|"}


def signal_label(signal: Any, quantity: Any) -> str:
    """|θ|, |dθ/dt|, or for a lean reference |θ − θ_ref|, |dθ/dt − dθ_ref/dt|."""
    s = str(signal) if isinstance(signal, str) and signal.strip() else None
    if s is None or s in QUANTITY:
        return QUANTITY.get(s or str(quantity), str(quantity))
    t = s
    for a, b in (("theta_ref_dot", "dθ_ref/dt"), ("theta_dot", "dθ/dt"), ("theta_ref", "θ_ref"), ("theta", "θ"),
                 (" - ", " − ")):
        t = t.replace(a, b)
    return f"|{t}|"
SUPREMUM = {"a_posteriori": "a posteriori", "a_priori": "a priori"}


def _unit_of(section: str, key: str) -> str:
    """The unit recorded in the scenario schema for a field (empty when unknown)."""
    try:
        from . import scenario as sc_mod

        model = getattr(sc_mod, section)
        extra = model.model_fields[key].json_schema_extra or {}
        unit = extra.get("unit", "")
    except Exception:  # the schema is optional decoration here
        return ""
    return "" if unit in ("1", None) else _pretty_unit(str(unit))


def _pretty_unit(u: str) -> str:
    return u.replace("^2", "²").replace("^3", "³")


def _is_key(key: str) -> bool:
    try:
        from .scenario import key_field

        key_field(key)
    except Exception:
        return False
    return True


def _key_unit(key: str) -> str:
    """Unit of a dotted scenario key (scooter.mass, controllers.PD.estimates.mass, ...)."""
    try:
        from .scenario import key_field

        f, _, _ = key_field(key)
        unit = (f.json_schema_extra or {}).get("unit", "")
    except Exception:
        return ""
    return "" if unit in ("1", None) else _pretty_unit(str(unit))


UNIT_SUFFIXES = (
    ("_kgm2", "kg m²"), ("_Nms_rad", "N m s/rad"), ("_Nm_rad", "N m/rad"), ("_deg_s", "deg/s"),
    ("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_Nm", "N m"), ("_kg", "kg"), ("_deg", "deg"), ("_rad", "rad"),
    ("_Hz", "Hz"), ("_hz", "Hz"), ("_rpm", "rpm"), ("_m", "m"), ("_s", "s"),
)


def split_unit(name: str) -> tuple[str, str]:
    for suffix, unit in UNIT_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], unit
    return name, ""


def input_label(name: str, controller: str | None = None) -> str:
    """A sampled input as a reader knows it: ``scooter.mass [kg]``, ``PDFLU estimate: mass [kg]``.

    Column names of runs.csv and sensitivity.csv are scenario keys, with the unit appended
    unless the key carries it already (``scooter.mass_kg`` but ``initial.roll_deg``).
    """
    unit = _key_unit(name)
    if unit or _is_key(name):
        base = name
    else:
        base, unit = split_unit(name)
    m = re.fullmatch(r"controllers\.([^.]+)\.(estimates|measurement|actuator)\.(.+)", base)
    if m:
        what = {"estimates": "estimate", "measurement": "measurement", "actuator": "actuator"}[m.group(2)]
        base = f"{m.group(1)} {what}: {m.group(3)}" if m.group(1) != controller else f"{what}: {m.group(3)}"
    else:
        m = re.fullmatch(r"controllers\.([^.]+)\.(.+)", base)
        if m:
            base = f"{m.group(1)}: {m.group(2)}" if m.group(1) != controller else m.group(2)
    return f"{base} [{unit}]" if unit else base


def _angle_unit(unit: str) -> tuple[float, str]:
    """Scale and displayed unit for a stored unit (angles in degrees)."""
    u = str(unit)
    if u == "rad":
        return DEG, "deg"
    if u == "rad/s":
        return DEG, "deg/s"
    return 1.0, u


def metric_label(metric: str) -> tuple[str, float, str]:
    """(label, scale, unit) of a Monte Carlo metric; values are divided by scale."""
    base, unit = split_unit(metric)
    scale = 1.0
    if unit == "rad":
        scale, unit = DEG, "deg"
    elif unit == "rad/s":
        scale, unit = DEG, "deg/s"
    known = {
        "theta_max": "max |θ| after the settle time",
        "theta_max_time": "time of max |θ|",
        "theta_dot_max": "max |dθ/dt| after the settle time",
        "tau_peak": "peak |τ|",
        "tau_rms": "RMS τ",
        "settle_time": "settle time",
        "k_eff": "K_eff",
        "e_max": "max |θ − θ_ref| after the settle time",
        "e_max_time": "time of max |θ − θ_ref|",
        "e_dot_max": "max |dθ/dt − dθ_ref/dt| after the settle time",
        "lean_ref_max": "max lean reference θ_ref",
        "torque_limit_time": "time at the torque limit",
        "wheel_speed_max": "max wheel speed (relative to the frame)",
        "wheel_limit_time": "time at the wheel-speed limit",
    }
    if base in known:
        return known[base], scale, unit
    m = re.fullmatch(r"(theta|theta_dot)_(paper|l1|tight)_(post|prior)_(bound|ratio)", base)
    if m:
        q, fam, sup, what = m.groups()
        sup = "a posteriori" if sup == "post" else "a priori"
        if what == "bound":
            return f"{FAMILY[fam]} bound on {QUANTITY[q]} ({sup})", scale, unit
        return f"measured / {FAMILY[fam]} bound, {QUANTITY[q]} ({sup})", scale, unit or "-"
    return metric, scale, unit


def event_label(metric: str, note: Any) -> str:
    m = re.fullmatch(r"P\((.*)\)", str(metric))
    inner = m.group(1) if m else str(metric)
    if inner == "fallen":
        return "falls"
    m = re.fullmatch(r"(theta|theta_dot)_(paper|l1|tight)_(post|prior)_violated", inner)
    if m:
        q, fam, sup = m.groups()
        return f"{QUANTITY[q]} exceeds the {FAMILY[fam]} bound ({'a posteriori' if sup == 'post' else 'a priori'})"
    if isinstance(note, str) and note.strip():
        return note.strip()
    return inner


def _sentence_join(items: list[str]) -> str:
    items = [i for i in items if i]
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


# ============================================================================ scenario in words


def _g(d: dict | None, key: str, default: Any = None) -> Any:
    return d.get(key, default) if isinstance(d, dict) else default


def describe_path(p: dict) -> str:
    t = _g(p, "type")
    if t == "lemniscate":
        s = f"a lemniscate of Bernoulli of half-width a = {fnum(_g(p, 'a'))} m"
    elif t == "circle":
        s = f"a circle of radius {fnum(_g(p, 'radius'))} m to the {_g(p, 'direction', 'left')}"
    elif t == "straight":
        s = "a straight line"
    elif t == "lane_change":
        off = _float(_g(p, "offset")) or 0.0
        s = (f"a lane change of {fnum(abs(off))} m to the {'left' if off >= 0 else 'right'} over "
             f"{fnum(_g(p, 'length'))} m, after {fnum(_g(p, 'start'))} m of straight road")
    elif t == "waypoints":
        n = len(_g(p, "x_m", []) or [])
        s = f"a smoothed spline through {n} waypoints" + (" (a closed loop)" if _g(p, "closed") else "")
    else:
        s = f"a path of type {t!r}"
    h = _float(_g(p, "heading_deg"))
    if h:
        s += f", starting at a heading of {fnum(h)}°"
    return s


def describe_steering(s: dict) -> str:
    t = _g(s, "type")
    if t == "constant":
        return f"a constant steering angle of {fnum(_g(s, 'angle_deg'))}°"
    if t == "step":
        return (f"a smooth step of the steering angle to {fnum(_g(s, 'angle_deg'))}° at t = {fnum(_g(s, 'time'))} s "
                f"(over {fnum(_g(s, 'transition_time'))} s)")
    if t == "ramp":
        return (f"a steering ramp to {fnum(_g(s, 'angle_deg'))}° between t = {fnum(_g(s, 'start_time'))} s and "
                f"{fnum(_g(s, 'end_time'))} s")
    if t == "sine":
        txt = (f"a sinusoidal steering angle of amplitude {fnum(_g(s, 'amplitude_deg'))}° at "
               f"{fnum(_g(s, 'frequency_hz'))} Hz")
        if _float(_g(s, "offset_deg")):
            txt += f" about {fnum(_g(s, 'offset_deg'))}°"
        if _float(_g(s, "phase_deg")):
            txt += f" (phase {fnum(_g(s, 'phase_deg'))}°)"
        return txt
    if t == "triangle":
        return (f"a triangle-wave steering angle of amplitude {fnum(_g(s, 'amplitude_deg'))}° and period "
                f"{fnum(_g(s, 'period'))} s")
    if t == "chirp":
        return (f"a steering chirp of amplitude {fnum(_g(s, 'amplitude_deg'))}° from "
                f"{fnum(_g(s, 'start_frequency_hz'))} Hz to {fnum(_g(s, 'end_frequency_hz'))} Hz over "
                f"{fnum(_g(s, 'sweep_time'))} s")
    if t == "table":
        v = [x for x in (_g(s, "steering_deg", []) or []) if _float(x) is not None]
        rng = f" between {fnum(min(v))}° and {fnum(max(v))}°" if v else ""
        return f"a steering angle from a table of {len(v)} samples{rng}"
    return f"a steering input of type {t!r}"


def describe_speed(v: dict) -> str:
    t = _g(v, "type")
    if t == "constant":
        return f"a constant speed of {fnum(_g(v, 'speed'))} m/s"
    if t == "sinusoid":
        mean, amp = _float(_g(v, "mean")) or 0.0, _float(_g(v, "amplitude")) or 0.0
        return (f"the sinusoidal speed v(t) = {fnum(mean)} + {fnum(amp)} sin({fnum(_g(v, 'angular_frequency_rad_s'))} "
                f"rad/s · t + {fnum(_g(v, 'phase_deg'))}°) m/s, between {fnum(mean - amp)} and {fnum(mean + amp)} m/s")
    if t == "trapezoid":
        txt = (f"a speed rising from {fnum(_g(v, 'start_speed'))} m/s to {fnum(_g(v, 'cruise_speed'))} m/s "
               f"(acceleration up to {fnum(_g(v, 'acceleration'))} m/s²")
        if _float(_g(v, "start_time")):
            txt += f", from t = {fnum(_g(v, 'start_time'))} s"
        txt += ")"
        if _g(v, "brake_time") is not None:
            txt += (f", braking from t = {fnum(_g(v, 'brake_time'))} s at up to {fnum(_g(v, 'deceleration'))} m/s² "
                    f"to {fnum(_g(v, 'final_speed'))} m/s")
        if _float(_g(v, "start_speed")) == _float(_g(v, "cruise_speed")):
            txt = txt.replace(f"rising from {fnum(_g(v, 'start_speed'))} m/s to ", "of ")
        return txt
    if t == "table":
        vals = [x for x in (_g(v, "speed_m_s", []) or []) if _float(x) is not None]
        rng = f" between {fnum(min(vals))} and {fnum(max(vals))} m/s" if vals else ""
        return f"a speed from a table of {len(vals)} samples{rng}"
    return f"a speed profile of type {t!r}"


def scenario_sentences(sc: dict) -> list[Para]:
    out: list[Para] = []
    desc = str(sc.get("description") or "").strip()
    if desc:
        out.append(P(" ".join(desc.split())))
    inputs = sc.get("inputs") or {}
    speed = describe_speed(inputs.get("speed") or {})
    if inputs.get("path"):
        what = f"The scooter follows {describe_path(inputs['path'])} at {speed}."
    elif inputs.get("steering"):
        what = f"The steering angle is {describe_steering(inputs['steering'])}, at {speed}."
    else:
        what = f"The speed is {speed}."
    out.append(P(what))
    init = sc.get("initial") or {}
    model = sc.get("model")
    model_txt = {"corrected": "the corrected model (C = m h r ψ̈ + m h ψ̇ (v + h ψ̇ sin θ))",
                 "paper-as-printed": "the model as printed in the paper (v − h ψ̇ sin θ)"}.get(
        model, f"model {model!r}")
    out.append(P(f"Simulated for {fnum(sc.get('duration'))} s with a fixed time step of {fnum(sc.get('time_step'))} s "
                 f"(RK4), g = {fnum(sc.get('gravity'))} m/s², using {model_txt}; the run starts at a roll angle of "
                 f"{fnum(init.get('roll_deg'))}° and a roll rate of {fnum(init.get('roll_rate_deg_s'))}°/s."))
    an = sc.get("analysis") or {}
    st = an.get("settle_time")
    st_txt = ("the automatic settle time (five time constants of the slowest pole of the linearised upright loop, "
              "per controller)" if st == "auto" else f"a settle time of {fnum(st)} s")
    pl = sc.get("plausibility") or {}
    out.append(P(f"Peaks and bounds are measured after {st_txt}; a run whose |θ| exceeds "
                 f"{fnum(an.get('fall_angle_deg'))}° counts as a fall. Plausibility limits (warnings only): tyre "
                 f"friction μ = {fnum(pl.get('friction_coefficient'))}, steering limit "
                 f"{fnum(pl.get('steering_limit_deg'))}°, ground strike at {fnum(pl.get('ground_strike_deg'))}°."))
    return out


SCOOTER_ROWS = (
    ("mass", "mass m", "kg"),
    ("com_height", "COM height h", "m"),
    ("com_distance", "COM distance r (ahead of the rear contact)", "m"),
    ("roll_inertia", "roll inertia I_θ", "kg m²"),
    ("wheelbase", "wheelbase w_b", "m"),
)
MEASUREMENT_LABELS = {
    "speed_scale": ("measured speed scale", ""),
    "speed_bias": ("speed bias", "m/s"),
    "speed_noise_std": ("speed noise (std)", "m/s"),
    "steering_bias_deg": ("steering bias", "deg"),
    "steering_noise_std_deg": ("steering noise (std)", "deg"),
    "steering_rate_bias_deg_s": ("steering-rate bias", "deg/s"),
    "steering_rate_noise_std_deg_s": ("steering-rate noise (std)", "deg/s"),
    "roll_bias_deg": ("roll bias", "deg"),
    "roll_noise_std_deg": ("roll noise (std)", "deg"),
    "roll_rate_bias_deg_s": ("roll-rate bias", "deg/s"),
    "roll_rate_noise_std_deg_s": ("roll-rate noise (std)", "deg/s"),
}
ALWAYS_MEASUREMENT = ("speed_scale", "speed_bias")


def _num_cell(v: Any, true: Any = None) -> Cell:
    """A parameter value; an estimate differing from the true value is marked with its error."""
    if v is None:
        return cell(DASH, "na", True)
    fv, ft = _float(v), _float(true)
    if fv is None:
        return cell(str(v))
    txt = fnum(fv)
    if ft is not None and not math.isclose(fv, ft, rel_tol=1e-9, abs_tol=1e-12):
        if ft != 0:
            txt += f" ({'+' if fv > ft else '−'}{fnum(abs(fv / ft - 1.0) * 100, 2)} %)"
        return cell(txt, "warn", True)
    return cell(txt, "", True)


def parameter_table(sc: dict) -> Table:
    """The paper's Table I: true values and each controller's estimates side by side."""
    ctrls = [c for c in (sc.get("controllers") or []) if isinstance(c, dict)]
    names = [str(c.get("name", f"#{i + 1}")) for i, c in enumerate(ctrls)]
    scooter = sc.get("scooter") or {}
    heads = ["parameter", "unit", "true"] + [f"{n}" for n in names]
    rows: list[list[Cell]] = []
    keys = [k for k, _, _ in SCOOTER_ROWS] + [k for k in scooter if k not in {r[0] for r in SCOOTER_ROWS}]
    labels = {k: (lab, u) for k, lab, u in SCOOTER_ROWS}
    for k in keys:
        lab, unit = labels.get(k, (k.replace("_", " "), _unit_of("Scooter", k)))
        true = scooter.get(k)
        r = [cell(lab), cell(unit), _num_cell(true)]
        for c in ctrls:
            est = (c.get("estimates") or {}).get(k, true)
            r.append(_num_cell(true if est is None else est, true))
        rows.append(r)
    meas_keys: list[str] = []
    for c in ctrls:
        for k in (c.get("measurement") or {}):
            if k not in meas_keys:
                meas_keys.append(k)
    omitted = []
    for k in meas_keys:
        default = 1.0 if k.endswith("_scale") else 0.0
        vals = [(c.get("measurement") or {}).get(k, default) for c in ctrls]
        if k not in ALWAYS_MEASUREMENT and "_bias" not in k and all(_float(v) == default for v in vals):
            omitted.append(MEASUREMENT_LABELS.get(k, (k, ""))[0])
            continue
        lab, unit = MEASUREMENT_LABELS.get(k, (k.replace("_", " "), _unit_of("Measurement", k)))
        rows.append([cell(lab), cell(unit), _num_cell(default)] + [_num_cell(v, default) for v in vals])
    rows.append([cell("control law"), cell(""), cell(DASH, "na")] + [cell(LAW.get(c.get("law"), str(c.get("law"))))
                                                                    for c in ctrls])
    rows.append([cell("K_p"), cell("N m/rad"), cell(DASH, "na")] + [_num_cell(c.get("kp")) for c in ctrls])
    rows.append([cell("K_d"), cell("N m s/rad"), cell(DASH, "na")] + [_num_cell(c.get("kd")) for c in ctrls])
    extra_scalars: list[str] = []
    for c in ctrls:
        for k, v in c.items():
            if k in ("name", "law", "kp", "kd", "estimates", "measurement") or k in extra_scalars:
                continue
            if isinstance(v, (dict, str)) or v is None or _float(v) is not None:
                extra_scalars.append(k)
    for k in extra_scalars:
        vals = [c.get(k) for c in ctrls]
        if all(v is None or v == {} for v in vals):
            continue
        if any(isinstance(v, dict) for v in vals):
            cells = []
            for v in vals:
                if not isinstance(v, dict):
                    cells.append(cell(DASH, "na"))
                    continue
                parts: list[Inline] = [str(v.get("type")).replace("_", " ")] if "type" in v else []
                for kk, vv in v.items():
                    if kk == "type" or vv is None:
                        continue
                    base, u = split_unit(kk)
                    u = _unit_of(k.capitalize(), kk) or u
                    if parts:
                        parts.append(Br())
                    parts.append(f"{base.replace('_', ' ')} {fnum(vv) if _float(vv) is not None else vv}"
                                 f"{' ' + u if u else ''}")
                cells.append(Cell(parts) if parts else cell(DASH))
            rows.append([cell(k.replace("_", " ")), cell(""), cell(DASH, "na")] + cells)
            continue
        if any(isinstance(v, str) for v in vals):
            rows.append([cell(k.replace("_", " ")), cell(""), cell(DASH, "na")]
                        + [cell(DASH, "na") if v is None else cell(str(v)) for v in vals])
            continue
        if all(_float(v) in (None, 0.0) for v in vals):
            omitted.append(k.replace("_", " "))
            continue
        label = {"control_rate_hz": "control rate (sampled-data)", "delay": "sensing/computation delay"}.get(
            k, split_unit(k)[0].replace("_", " "))
        unit = _unit_of("Controller", k)
        rows.append([cell(label), cell(unit), cell(DASH, "na")]
                    + [cell("continuous", "na") if v is None else _num_cell(v) for v in vals])
    notes: list[list[Inline]] = [["The true column is the plant; each controller's column holds what it believes "
                                  "(estimates) and how it measures. Values that differ from the truth are "
                                  "highlighted with their relative error."]]
    if omitted:
        notes.append([f"Zero for every controller (not shown): {', '.join(omitted)}."])
    return Table(heads, rows, "Parameters (cf. the paper's Table I): true values and each controller's "
                              "estimates, measurement errors and gains", notes)


def _dist_text(spec: dict, unit: str) -> str:
    d = spec.get("distribution")
    u = f" {unit}" if unit else ""
    rel = bool(spec.get("relative"))
    if rel:
        u = " × nominal"
    if d == "fixed":
        return f"fixed at {fnum(spec.get('value'))}{u}"
    if d == "uniform":
        return f"uniform on [{fnum(spec.get('low'))}, {fnum(spec.get('high'))}]{u}"
    if d == "normal":
        return f"normal, mean {fnum(spec.get('mean'))}{u}, std {fnum(spec.get('std'))}{u}"
    if d == "truncated_normal":
        return (f"normal, mean {fnum(spec.get('mean'))}{u}, std {fnum(spec.get('std'))}{u}, truncated to "
                f"[{fnum(spec.get('low'))}, {fnum(spec.get('high'))}]{u}")
    if d == "lognormal":
        return f"lognormal, median {fnum(spec.get('median'))}{u}, σ of the log {fnum(spec.get('sigma'))}"
    rest = ", ".join(f"{k} {v}" for k, v in spec.items() if k != "distribution")
    return f"{d}: {rest}"


def uncertainty_blocks(sc: dict, m: dict) -> list:
    u = sc.get("uncertainty")
    if not isinstance(u, dict):
        return []
    params = u.get("parameters") or {}
    rows = []
    for key, spec in params.items():
        if not isinstance(spec, dict):
            continue
        unit = _key_unit(key)
        rows.append(row(Code(key), _dist_text(spec, unit)))
    blocks: list = []
    est = u.get("estimates")
    est_txt = {"fixed": "the controllers keep their (possibly wrong) estimates while the truth varies",
               "relative_to_truth": "the controllers' estimates follow the sampled truth (relative errors kept)"}.get(
        est, f"estimates: {est}")
    plan = {"latin_hypercube": "Latin hypercube", "random": "independent random sampling",
            "sobol": "Sobol sequence"}.get(u.get("plan"), str(u.get("plan")))
    runs = m.get("runs", u.get("runs"))
    seed = m.get("seed", u.get("seed"))
    reps = u.get("replicates")
    blocks.append(P(f"{fint(runs)} runs, {plan}"
                    + (f" in {fint(reps)} independent replicates" if u.get("plan") != "random" and reps
                       and (_float(reps) or 0) > 1 else "")
                    + f", seed {seed}; {est_txt}."))
    if rows:
        blocks.append(Table(["sampled quantity", "distribution"], rows,
                            "Uncertain quantities of the Monte Carlo study (each sampled independently)"))
    return blocks


# ============================================================================ sections


class Builder:
    """Collects blocks; numbers tables and figures; records the table of contents."""

    def __init__(self):
        self.blocks: list = []
        self.toc: list[tuple[int, str, str]] = []
        self.n_tables = 0
        self.n_figures = 0
        self.md_images: list[tuple[Path, str]] = []

    def heading(self, level: int, text: str, anchor: str, toc: bool = True) -> None:
        self.blocks.append(Heading(level, text, anchor))
        if toc:
            self.toc.append((level, text, anchor))

    def add(self, *blocks) -> None:
        for b in blocks:
            self._number(b)
            self.blocks.append(b)

    def _number(self, b) -> None:
        if isinstance(b, Table):
            self.n_tables += 1
            b.number = self.n_tables
        elif isinstance(b, Figure):
            self.n_figures += 1
            b.number = self.n_figures
        elif isinstance(b, Details):
            for x in b.blocks:
                self._number(x)


def _figure(st: Study, idx: int, name: str, caption: str, alt: str) -> Figure | None:
    if name not in st.images:
        return None
    p, w, h = st.images[name]
    return Figure(p, caption, alt, w, h, md_name=f"s{idx}_{name}")


def _controllers(st: Study) -> list[str]:
    names = st.manifest.get("controllers")
    if isinstance(names, list) and names:
        return [str(n) for n in names]
    for t in ("summary.csv", "sweep.csv"):
        f = st.table(t)
        if f is not None:
            return list(dict.fromkeys(f["controller"]))
    return []


def _poles(r: pd.Series) -> str:
    out = []
    for which in ("slow", "fast"):
        re_, im = _float(r.get(f"pole_{which}_re_1_s")), _float(r.get(f"pole_{which}_im_1_s"))
        if re_ is None or math.isnan(re_):
            continue
        if im is not None and not math.isnan(im) and abs(im) > 1e-12:
            out.append(f"{fnum(re_, 3)} ± {fnum(abs(im), 3)}i")
        else:
            out.append(fnum(re_, 3))
    if len(out) == 2 and out[0] == out[1] and "±" in out[0]:
        out = out[:1]
    return ", ".join(out) if out else DASH


def summary_table(st: Study, nominal: bool) -> Table:
    s = st.tables["summary.csv"]
    heads = ["controller", "law", "K_p\n[N m/rad]", "K_d\n[N m s/rad]", "K_eff\n[N m/rad]", "ζ\n[-]",
             "poles\n[1/s]", "settle\ntime [s]", "max |θ|\n[deg]", "at t\n[s]", "max |dθ/dt|\n[deg/s]",
             "peak |τ|\n[N m]", "RMS τ\n[N m]", "upright", "fell\n(at t)"]
    rows = []
    for _, r in s.iterrows():
        stable = as_bool(r.get("upright_stable"))
        fell = as_bool(r.get("fallen"))
        rows.append([
            cell(Strong(str(r["controller"]))), cell(LAW.get(r.get("law"), str(r.get("law", DASH))).split(" (")[0]),
            cell(fnum(r.get("kp_Nm_rad")), num=True), cell(fnum(r.get("kd_Nms_rad")), num=True),
            cell(fnum(r.get("k_eff_Nm_rad")), num=True), cell(fnum(r.get("damping_ratio"), 3), num=True),
            cell(_poles(r), num=True), cell(fnum(r.get("settle_time_s"), 3), num=True),
            cell(fdeg(r.get("theta_max_rad")), num=True), cell(fnum(r.get("theta_max_time_s")), num=True),
            cell(fdeg(r.get("theta_dot_max_rad_s")), num=True), cell(fnum(r.get("tau_peak_Nm")), num=True),
            cell(fnum(r.get("tau_rms_Nm")), num=True),
            cell("stable" if stable else ("UNSTABLE" if stable is False else DASH),
                 "ok" if stable else ("bad" if stable is False else "na")),
            Cell([Tag("yes", "bad"), Br(), f"{fnum(r.get('fall_time_s'))} s"], "bad") if fell else
            cell("no" if fell is False else DASH, "ok" if fell is False else "na"),
        ])
    what = "the nominal run (sampled quantities at their nominal values)" if nominal else "each controller"
    return Table(heads, rows, f"Results of {what}: linearised upright loop and measured peaks",
                 [["K_eff = K_p − G + Ĝ is the effective stiffness of the linearised upright loop "
                   "M θ̈ + K_d θ̇ + K_eff θ = d (G = m g h, Ĝ the controller's estimate of it for FL-PD, 0 for PD); "
                   "ζ its damping ratio. Peaks of |θ| and |dθ/dt| are taken after the settle time; peak and RMS "
                   "torque over the whole run."]])


HARDWARE_COLUMNS = (
    # column, header, formatter, shown when
    ("reference", "reference", str, lambda v: v not in ("upright", "", "nan")),
    ("actuator", "actuator", lambda v: str(v).replace("_", " "), lambda v: v not in ("ideal", "", "nan")),
    ("delay_s", "delay\n[s]", fnum, lambda v: (_float(v) or 0) > 0),
    ("e_max_rad", "max |θ − θ_ref|\n[deg]", fdeg, lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("e_dot_max_rad_s", "max |dθ/dt −\ndθ_ref/dt| [deg/s]", fdeg,
     lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("lean_ref_max_deg", "max lean\nreference [deg]", fnum,
     lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("torque_limit_time_s", "time at the\ntorque limit [s]", fnum, lambda v: (_float(v) or 0) > 0),
    ("wheel_speed_max_rpm", "max wheel\nspeed [rpm]", fnum,
     lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("wheel_limit_time_s", "time at the wheel-\nspeed limit [s]", fnum, lambda v: (_float(v) or 0) > 0),
)


def hardware_table(st: Study) -> Table | None:
    """Reference, actuator and delay results (summary.csv), when any controller has them."""
    s = st.tables["summary.csv"]
    cols = [(c, h, f) for c, h, f, shown in HARDWARE_COLUMNS
            if c in s.columns and any(shown(v if not isinstance(v, float) or not math.isnan(v) else "nan")
                                      for v in s[c])]
    if not cols:
        return None
    rows = []
    for _, r in s.iterrows():
        vals = []
        for c, _, f in cols:
            v = r.get(c)
            missing = v is None or (isinstance(v, float) and math.isnan(v))
            vals.append(cell(DASH, "na") if missing else cell(f(v), num=f in (fnum, fdeg)))
        rows.append([cell(Strong(str(r["controller"])))] + vals)
    return Table(["controller"] + [h for _, h, _ in cols], rows,
                 "Reference, actuator and sensing delay of each controller, and what they did in the run",
                 [["θ_ref: the lean reference the controller tracks (the paper's controllers keep θ_ref = 0); for "
                   "such a controller the bounds below are on θ − θ_ref. Times at a limit count how long the "
                   "actuator's torque or wheel-speed limit was active."]])


def _verdict(r: pd.Series) -> tuple[str, str]:
    """(words, css class) of one bound row: held, VIOLATED, assumptions not met, not available."""
    bound = _float(r.get("bound"))
    raw = str(r.get("verdict", "") or "")
    if bound is None or math.isnan(bound):
        return (raw or "not available"), "na"
    violated = as_bool(r.get("violated"))
    if violated is None:
        violated = raw.startswith("violated")
    met = as_bool(r.get("assumptions_met"))
    if met is None:
        met = "assumptions not met" not in raw
    if met:
        return ("VIOLATED", "bad") if violated else ("held", "ok")
    return ("violated; assumptions not met" if violated else "held; assumptions not met"), "warn"


FAMILY_HEAD = {
    "paper": "paper: Theorem 1 / Lemma 1\n(not a worst case)",
    "l1": "L1 worst case\n(a guarantee if assumptions met)",
    "tight": "tight\n(a guarantee if assumptions met)",
}


def _bound_cell(r: pd.Series) -> Cell:
    scale, unit = _angle_unit(r.get("unit", "rad" if r.get("quantity") == "theta" else "rad/s"))
    u = f" {unit}" if unit else ""
    bound, meas = _float(r.get("bound")), _float(r.get("measured"))
    words, cls = _verdict(r)
    if bound is None or math.isnan(bound):
        head, _, rest = words.partition(":")
        parts: list[Inline] = [Tag(head.strip() or "not available", "na")]
        if rest.strip():
            parts += [Br(), rest.strip()]
        return Cell(parts, "na")
    ratio = _float(r.get("ratio"))
    if (ratio is None or math.isnan(ratio)) and bound and meas is not None:
        ratio = meas / bound
    parts = [Tag(words, cls), Br(), f"bound {fnum(bound / scale)}{u}"]
    if meas is not None and not math.isnan(meas):
        parts += [Br(), f"margin {fnum((bound - meas) / scale, 3)}{u}"]
    if ratio is not None and not math.isnan(ratio):
        parts += [Br(), f"ratio {fnum(ratio, 3)}"]
    return Cell(parts, cls if cls in ("bad", "warn") else "")


def bounds_table(b: pd.DataFrame, supremum: str, caption: str) -> Table:
    """One row per controller and quantity; per bound family its verdict, bound, margin, ratio."""
    sel = b[b["supremum"].astype(str) == supremum]
    fams = list(dict.fromkeys(sel["family"].astype(str)))
    fams = [f for f in ("paper", "l1", "tight") if f in fams] + [f for f in fams if f not in FAMILY_HEAD]
    heads = ["controller", "quantity", "measured peak"] + [FAMILY_HEAD.get(f, f) for f in fams]
    rows = []
    for (ctrl, q), g in sel.groupby(["controller", "quantity"], sort=False):
        scale, unit = _angle_unit(g["unit"].iloc[0] if "unit" in g.columns else
                                  ("rad" if q == "theta" else "rad/s"))
        meas = _float(g["measured"].iloc[0])
        r = [cell(Strong(str(ctrl))), cell(signal_label(g["signal"].iloc[0] if "signal" in g.columns else None, q)),
             cell(f"{fnum(meas / scale)} {unit}" if meas is not None else DASH, num=True)]
        for f in fams:
            x = g[g["family"].astype(str) == f]
            r.append(_bound_cell(x.iloc[0]) if not x.empty else cell(DASH, "na"))
        rows.append(r)
    notes: list[list[Inline]] = [["Margin = bound − measured peak (negative: violated by that much); ratio = "
                                  "measured / bound (above 1: violated). Angles in degrees."]]
    if "assumptions" in sel.columns:
        unmet = sel[sel["assumptions"].astype(str) != "met"]
        for ctrl, g in unmet.groupby("controller", sort=False):
            why = "; ".join(dict.fromkeys(str(x) for x in g["assumptions"] if str(x) != "nan"))
            fam = _sentence_join([FAMILY.get(f, f) for f in dict.fromkeys(g["family"])])
            notes.append([Strong(str(ctrl)), f": assumptions not met for the {fam} bounds ({why}); they are "
                                             f"reported but are not guarantees."])
    return Table(heads, rows, caption, notes)


def bounds_blocks(st: Study) -> list:
    b = st.tables["bounds.csv"]
    blocks: list = []
    blocks.append(P("Each bound is an ultimate bound plus the supremum of the free response of the linear part "
                    "over the analysis window (after the settle time). The paper's bounds (Theorem 1 for |θ|, "
                    "Lemma 1 for |dθ/dt|) are not worst-case bounds; the L1 and tight bounds are (for "
                    "|disturbance| ≤ its supremum). A bound is violated when the measured peak exceeds it. "
                    "Margin = bound − measured: positive means it held with that much room."))
    sups = list(dict.fromkeys(b["supremum"].astype(str)))
    if "a_posteriori" in sups:
        blocks.append(bounds_table(b, "a_posteriori", "Bounds with the a posteriori disturbance supremum (taken "
                                                      "along the simulated run) against the measured peaks"))
    others = [s for s in sups if s != "a_posteriori"]
    for s in others:
        t = bounds_table(b, s, f"Bounds with the {SUPREMUM.get(s, s)} disturbance supremum"
                               + (" (|sin θ| ≤ 1: known before the run)" if s == "a_priori" else ""))
        if "a_posteriori" in sups:
            blocks.append(Details(f"Bounds with the {SUPREMUM.get(s, s)} supremum ({len(t.rows)} rows)", [t]))
        else:
            blocks.append(t)
    return blocks


def warnings_blocks(st: Study) -> list:
    w = st.tables["warnings.csv"]
    blocks: list = []
    if w.empty:
        sc = st.scenario or {}
        pl = sc.get("plausibility") or {}
        blocks.append(P("No warnings: the inputs stay within the plausibility limits (friction μ = "
                        f"{fnum(pl.get('friction_coefficient'))}, steering limit "
                        f"{fnum(pl.get('steering_limit_deg'))}°, ground strike {fnum(pl.get('ground_strike_deg'))}°), "
                        "no controller fell and every upright is "
                        "stable in the linearised loop.", cls="ok"))
        return blocks
    kinds = {"lateral_acceleration": "tyres would slide", "steering_limit": "steering limit",
             "ground_strike": "ground strike", "fall": "fall", "unstable_upright": "unstable upright"}
    rows = []
    for _, r in w.iterrows():
        k = str(r.get("kind"))
        t = _float(r.get("time_s"))
        rows.append([cell(kinds.get(k, k.replace("_", " ")), "bad" if k in ("fall", "unstable_upright") else "warn"),
                     cell(Strong(str(r.get("controller")))),
                     cell(f"{fnum(t)} s" if t is not None and not math.isnan(t) else DASH, num=True),
                     cell(str(r.get("message", "")))])
    blocks.append(Table(["warning", "controller", "at t", "message"], rows,
                        "Warnings: plausibility limits exceeded, falls and unstable uprights"))
    return blocks


def _glance_det(st: Study, nominal: bool = False) -> list[list[Inline]]:
    items: list[list[Inline]] = []
    s, b, w = st.tables["summary.csv"], st.tables["bounds.csv"], st.tables["warnings.csv"]
    names = list(dict.fromkeys(s["controller"]))
    items.append([f"{len(names)} controller{'s' if len(names) != 1 else ''}: {', '.join(names)}."])
    avail = b[pd.to_numeric(b["bound"], errors="coerce").notna()]
    viol = avail[[(_verdict(r)[0].lower().startswith("violated")) for _, r in avail.iterrows()]] \
        if not avail.empty else avail
    n_na = len(b) - len(avail)
    if avail.empty:
        why = "; ".join(dict.fromkeys(map(str, b["verdict"]))) if "verdict" in b.columns else ""
        items.append([Tag("No bound is available", "na"), f" ({n_na} checks: {why})." if why else "."])
    elif viol.empty:
        n_f, n_s = b["family"].nunique(), b["supremum"].nunique()
        items.append([Tag("Every bound held" if not n_na else "Every available bound held", "ok"),
                      f": {len(avail)} checks ({n_f} bound families × |θ| and |dθ/dt| × {n_s} disturbance suprema × "
                      f"{b['controller'].nunique()} controllers{', nominal run' if nominal else ''})"
                      + (f"; {n_na} not available." if n_na else ".")])
    else:
        post = viol[viol["supremum"].astype(str) == "a_posteriori"]
        show = post if not post.empty else viol
        parts = []
        for _, r in show.head(6).iterrows():
            scale, unit = _angle_unit(r.get("unit", "rad"))
            parts.append(f"{r['controller']} {signal_label(r.get('signal'), r['quantity'])} > "
                         f"{FAMILY.get(r['family'], r['family'])} (measured {fnum(r['measured'] / scale)} {unit}, "
                         f"bound {fnum(r['bound'] / scale)} {unit})")
        more = f"; and {len(show) - 6} more" if len(show) > 6 else ""
        items.append([Tag(f"{len(viol)} of {len(avail)} bound checks violated"
                          f"{' in the nominal run' if nominal else ''}", "bad"),
                      f"{' (a posteriori shown)' if not post.empty else ''}: {'; '.join(parts)}{more}."])
    if "assumptions" in b.columns:
        unmet = b[b["assumptions"].astype(str) != "met"]
        if not unmet.empty:
            items.append([f"Assumptions not met (bounds are not guarantees) for "
                          f"{', '.join(dict.fromkeys(unmet['controller']))}."])
    fallen = s[[bool(as_bool(x)) for x in s.get("fallen", pd.Series(False, index=s.index))]]
    if fallen.empty:
        items.append(["No controller fell."])
    else:
        items.append([Strong("Fell: "), "; ".join(f"{r['controller']} at t = {fnum(r.get('fall_time_s'))} s"
                                                  for _, r in fallen.iterrows()) + "."])
    if "upright_stable" in s.columns:
        uns = s[[as_bool(x) is False for x in s["upright_stable"]]]
        if not uns.empty:
            items.append([Strong("Unstable upright"), " (linearised loop): "
                          + ", ".join(f"{r['controller']} (K_eff = {fnum(r.get('k_eff_Nm_rad'))} N m/rad)"
                                      for _, r in uns.iterrows()) + "."])
    ok = s[[not bool(as_bool(x)) for x in s.get("fallen", pd.Series(False, index=s.index))]]
    if not ok.empty:
        i = ok["theta_max_rad"].idxmax()
        j = ok["tau_peak_Nm"].idxmax()
        items.append([f"Largest max |θ| after settling {fdeg(ok.loc[i, 'theta_max_rad'])}° "
                      f"({ok.loc[i, 'controller']}); "
                      f"largest peak |τ| {fnum(ok.loc[j, 'tau_peak_Nm'])} N m ({ok.loc[j, 'controller']})."])
    items.append([f"{len(w)} warning{'s' if len(w) != 1 else ''}."])
    return items


def response_figures(st: Study, idx: int, b: Builder, nominal: bool) -> None:
    of = "the nominal run: " if nominal else ""
    figs = [
        ("inputs.png", f"Inputs ({of}cf. the paper's Fig. 2): (a) the planned path (grey, if the scenario gives one) "
                       "and the trajectory travelled with each controller [m]; (b) the speed v [m/s] and the "
                       "steering angle δ [deg] commanded by the planner against time t [s].", "inputs"),
        ("roll.png", f"Roll angle θ(t) [deg] of {of}every controller (cf. the paper's Fig. 3). From each controller's "
                     "settle time on, horizontal lines mark ±the paper's Theorem 1 bound (dashed) and ±the tight "
                     "bound (dotted), both with the a posteriori disturbance supremum. A controller whose trajectory "
                     "equals another's is drawn once (legend: '= …').", "roll angle"),
        ("roll_rate.png", f"Roll rate dθ/dt(t) [deg/s] of {of}every controller, with ±the paper's Lemma 1 bound "
                          "(dashed) and ±the tight bound (dotted) from the settle time.", "roll rate"),
        ("torque.png", f"Balancing torque τ(t) [N m] commanded by {of}every controller.", "torque"),
        ("wheel_speed.png", f"Momentum-wheel speed relative to the frame [rpm] of {of}every controller with a "
                            "momentum wheel, with its speed limit (dashed); the wheel stores the angular impulse "
                            "the frame receives.", "wheel speed"),
    ]
    if _lean_controllers(st):
        lean = ", ".join(_lean_controllers(st))
        figs[1] = (figs[1][0], figs[1][1] + f" {lean} tracks a lean reference θ_ref(t) (dash-dotted); its bounds are "
                                            "on θ − θ_ref and drawn around the reference.", figs[1][2])
        figs[2] = (figs[2][0], figs[2][1] + f" For {lean} the bounds are drawn around the reference's rate.",
                   figs[2][2])
    for name, cap, alt in figs:
        f = _figure(st, idx, name, cap, alt)
        if f is not None:
            b.add(f)


def deterministic_section(st: Study, idx: int, b: Builder, nominal: bool = False) -> None:
    a = f"s{idx}"
    b.heading(3, "Results", f"{a}-results")
    b.add(summary_table(st, nominal))
    hw = hardware_table(st)
    if hw is not None:
        b.add(hw)
    response_figures(st, idx, b, nominal)
    b.heading(3, "Theoretical bounds" + (" (nominal run)" if nominal else ""), f"{a}-bounds")
    b.add(*bounds_blocks(st))
    b.heading(3, "Warnings" + (" (nominal run)" if nominal else ""), f"{a}-warnings")
    b.add(*warnings_blocks(st))


# ----------------------------------------------------------------------------- Monte Carlo


def _mc(st: Study) -> pd.DataFrame:
    return st.tables["mc_summary.csv"]


def probability_tables(st: Study) -> list:
    """Falls and bound exceedances with Wilson intervals; a priori bounds folded away."""
    s = _mc(st)
    pr = s[s["kind"].astype(str) == "probability"]
    if pr.empty:
        return []
    names = list(dict.fromkeys(pr["controller"]))
    metrics = list(dict.fromkeys(pr["metric"]))
    heads = ["event"] + [f"{n}\nruns · probability [95 % interval]" for n in names]

    def make(ms: list[str], caption: str, notes: bool) -> Table:
        rows = []
        for met in ms:
            g = pr[pr["metric"] == met]
            note = g["note"].iloc[0] if "note" in g.columns else None
            r = [cell(event_label(met, note))]
            for n in names:
                x = g[g["controller"] == n]
                if x.empty:
                    r.append(cell(DASH, "na"))
                    continue
                x = x.iloc[0]
                nn, k = _float(x.get("n")), _float(x.get("count"))
                if not nn:
                    r.append(cell("n/a (no run had this bound)", "na"))
                    continue
                p = _float(x.get("mean"))
                lo, hi = _float(x.get("ci_low")), _float(x.get("ci_high"))
                cls = "bad" if p and p > 0 else ""
                r.append(cell(f"{fint(k)} of {fint(nn)} · {fpct(p)} [{fpct(lo)}, {fpct(hi)}]", cls, num=True))
            rows.append(r)
        interval = str(pr["interval"].iloc[0]) if "interval" in pr.columns else "Wilson 95 %"
        nt = [[f"Intervals: {interval} score interval for a proportion (zero counts still give a positive upper "
               "limit). A posteriori: each run's bound with the disturbance supremum of that run; a priori: with "
               "|sin θ| ≤ 1."]] if notes else []
        return Table(heads, rows, caption, nt)

    prior = [m for m in metrics if "_prior_" in m]
    main = [m for m in metrics if m not in prior]
    out: list = [make(main, "Probabilities over the runs: falls and each bound being exceeded (a posteriori "
                            "suprema)", True)]
    lean = _lean_controllers(st)
    if lean:
        out[0].notes.append([f"For {', '.join(lean)} (lean reference) the bounds are on θ − θ_ref and "
                             f"dθ/dt − dθ_ref/dt: read |θ| and |dθ/dt| in the bound rows as these."])
    if prior:
        t = make(prior, "Probabilities of exceeding the bounds with a priori suprema", False)
        out.append(Details(f"Bounds with a priori suprema exceeded ({len(prior)} rows)", [t]))
    return out


def _lean_controllers(st: Study) -> list[str]:
    ctrls = (st.scenario or {}).get("controllers") or []
    return [str(c.get("name")) for c in ctrls if isinstance(c, dict) and c.get("reference") == "lean"]


MAIN_METRICS = ("theta_max_rad", "theta_dot_max_rad_s", "e_max_rad", "e_dot_max_rad_s", "tau_peak_Nm", "tau_rms_Nm",
                "torque_limit_time_s", "wheel_speed_max_rpm", "wheel_limit_time_s")


def quantile_table(st: Study, metrics: Iterable[str] | None, caption: str, exclude: Iterable[str] = ()) -> Table | None:
    s = _mc(st)
    co = s[s["kind"].astype(str) == "continuous"]
    if metrics is not None:
        co = co[co["metric"].isin(list(metrics))]
    co = co[~co["metric"].isin(list(exclude))]
    if co.empty:
        return None
    heads = ["controller", "quantity", "unit", "mean\n[95 % interval]", "std", "5 %", "median", "95 %", "99 %", "runs"]
    rows = []
    order = list(dict.fromkeys(co["controller"]))
    for n in order:
        g = co[co["controller"] == n]
        if metrics is not None:
            g = g.set_index("metric").reindex([m for m in metrics if m in set(g["metric"])]).reset_index()
        for _, r in g.iterrows():
            lab, scale, unit = metric_label(str(r["metric"]))

            def v(c, sig=4):
                x = _float(r.get(c))
                return DASH if x is None or math.isnan(x) else fnum(x / scale, sig)

            rows.append([cell(Strong(n)), cell(lab), cell(unit or "-"),
                         cell(f"{v('mean')} [{v('ci_low')}, {v('ci_high')}]", num=True), cell(v("std", 3), num=True),
                         cell(v("q05"), num=True), cell(v("q50"), num=True), cell(v("q95"), num=True),
                         cell(v("q99"), num=True), cell(fint(r.get("n")), num=True)])
    interval = str(co["interval"].iloc[0]).replace("+-", "±") if "interval" in co.columns else ""
    notes = [[f"Interval of the mean: {interval}."]] if interval and interval != "nan" else []
    return Table(heads, rows, caption, notes)


def sensitivity_tables(st: Study) -> list:
    s = st.tables["sensitivity.csv"]
    if s.empty:
        return [P("No sensitivity table: the study samples no inputs with a measurable effect.")]
    out: list = []
    outputs = list(dict.fromkeys(s["output"]))
    for n in dict.fromkeys(s["controller"]):
        g = s[s["controller"] == n]
        first = outputs[0]
        ref = g[g["output"] == first].copy()
        ref["_order"] = pd.to_numeric(ref["spearman"], errors="coerce").abs().fillna(-1.0)
        inputs = list(ref.sort_values("_order", ascending=False)["input"])
        inputs += [i for i in dict.fromkeys(g["input"]) if i not in inputs]
        heads = ["rank", "sampled input"]
        for o in outputs:
            lab = metric_label(o)[0].replace(" after the settle time", "")
            heads += [f"Spearman ρ with\n{lab} [95 % interval]", f"PRCC with\n{lab} [95 % interval]"]
        rows = []
        for k, inp in enumerate(inputs, 1):
            r = [cell(str(k), num=True), cell(input_label(inp, n))]
            for o in outputs:
                x = g[(g["output"] == o) & (g["input"] == inp)]
                if x.empty:
                    r += [cell(DASH, "na"), cell(DASH, "na")]
                    continue
                x = x.iloc[0]
                rho = _float(x.get("spearman"))
                strong = rho is not None and not math.isnan(rho) and abs(rho) >= 0.3
                r.append(cell(f"{fnum(rho, 2)} [{fnum(x.get('spearman_low'), 2)}, {fnum(x.get('spearman_high'), 2)}]",
                              "warn" if strong else "", num=True))
                r.append(cell(f"{fnum(x.get('prcc'), 2)} [{fnum(x.get('prcc_low'), 2)}, {fnum(x.get('prcc_high'), 2)}]"
                              if "prcc" in x else DASH, num=True))
            rows.append(r)
        out.append(Table(heads, rows, f"{n}: sensitivity ranking of the sampled inputs (by |Spearman ρ| with "
                                      f"{metric_label(first)[0]})",
                         [["Spearman ρ: rank correlation of the input with the output over all runs (−1 to 1); PRCC: "
                           "partial rank correlation, the effect of one input with the others held fixed in rank. "
                           "|ρ| ≥ 0.3 highlighted."]]))
    return out


def worst_runs_tables(st: Study, top: int = 5) -> list[Table]:
    """Per controller, the runs with the largest max |θ| and their sampled inputs (runs.csv)."""
    r = st.tables["runs.csv"]
    out = []
    sampled = [c for c in r.columns if c.startswith(("scooter.", "initial.", "controllers.", "inputs."))]
    for n in dict.fromkeys(r["controller"]):
        g = r[r["controller"] == n].sort_values("theta_max_rad", ascending=False, kind="stable").head(top)
        own = [c for c in sampled if not c.startswith("controllers.") or c.startswith(f"controllers.{n}.")]
        own = [c for c in own if g[c].notna().any()]
        heads = ["run", "max |θ|\n[deg]", "peak |τ|\n[N m]", "fell"]
        for c in own:
            lab = input_label(c, n)
            heads.append(lab.replace(" [", "\n[", 1) if " [" in lab else lab)
        rows = []
        for _, x in g.iterrows():
            fell = as_bool(x.get("fallen"))
            rows.append([cell(fint(x["run"]), num=True), cell(fdeg(x["theta_max_rad"]), num=True),
                         cell(fnum(x.get("tau_peak_Nm")), num=True),
                         cell("yes" if fell else "no", "bad" if fell else "")]
                        + [cell(fnum(x[c]), num=True) for c in own])
        out.append(Table(heads, rows, f"{n}: the {len(rows)} runs with the largest max |θ| and their sampled values"))
    return out


def _glance_mc(st: Study) -> list[list[Inline]]:
    m = st.manifest
    s = _mc(st)
    items: list[list[Inline]] = []
    plan = {"latin_hypercube": "Latin hypercube", "random": "random", "sobol": "Sobol"}.get(m.get("plan"),
                                                                                             m.get("plan"))
    items.append([f"{fint(m.get('runs'))} Monte Carlo runs ({plan}, seed {m.get('seed')}) of "
                  f"{len(_controllers(st))} controllers; statistics over every run"
                  + (f", envelope figure from {fint(m.get('reservoir_runs'))} stored runs" if m.get("reservoir_runs")
                     else "") + "."])
    idx = s.set_index(["controller", "metric"])
    for n in dict.fromkeys(s["controller"]):
        parts = []

        def prob(metric, label):
            try:
                r = idx.loc[(n, metric)]
            except KeyError:
                return
            if isinstance(r, pd.DataFrame):
                r = r.iloc[0]
            if not _float(r.get("n")):
                return
            parts.append(f"{label} {fpct(r['mean'])} [{fpct(r.get('ci_low'))}, {fpct(r.get('ci_high'))}]")

        prob("P(fallen)", "P(fall)")
        prob("P(theta_paper_post_violated)", "P(|θ| > paper bound)")
        prob("P(theta_tight_post_violated)", "P(|θ| > tight bound)")
        for metric, label, scale, unit in (("theta_max_rad", "max |θ|", DEG, "°"), ("tau_peak_Nm", "peak |τ|", 1.0,
                                                                                  " N m")):
            try:
                r = idx.loc[(n, metric)]
                if isinstance(r, pd.DataFrame):
                    r = r.iloc[0]
                parts.append(f"95 % quantile of {label} {fnum(_float(r['q95']) / scale)}{unit}")
            except (KeyError, TypeError):
                pass
        items.append([Strong(n), ": " + "; ".join(parts) + "."])
    return items


def _notes(st: Study, name: str) -> list:
    lines = [line.strip() for line in st.texts.get(name, "").splitlines() if line.strip()]
    if not lines:
        return []
    return [P("Notes recorded with the study (", Code(name), "):"), Bullets([[line] for line in lines])]


def montecarlo_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    b.heading(3, "Monte Carlo statistics", f"{a}-mc")
    b.add(*_notes(st, "mc_notes.txt"))
    b.add(*probability_tables(st))
    qt = quantile_table(st, MAIN_METRICS, "Peaks over the runs: mean with its interval and quantiles")
    if qt is not None:
        b.add(qt)
    rest = quantile_table(st, None, "Per-run bounds and measured/bound ratios over the runs", exclude=MAIN_METRICS)
    if rest is not None:
        b.add(Details(f"Per-run bounds and ratios ({len(rest.rows)} rows)", [rest]))
    n_runs = fint(st.manifest.get("runs"))
    res = st.manifest.get("reservoir_runs")
    figs = [
        ("mc_envelope.png", f"Roll angle envelope θ(t) [deg] per controller over the {fint(res) if res else 'stored'} "
                            f"runs kept for plotting (of {n_runs}): shaded min–max and 5–95 % bands, the median "
                            "(solid) "
                            "and the nominal run (black dashed); grey lines: the nominal run's paper (dashed) and "
                            "tight (dotted) bounds.", "roll angle envelope"),
        ("mc_max_roll_ecdf.png", f"Empirical cumulative distribution over all {n_runs} runs of the measured max |θ| "
                                 "after the settle time (solid) and of each run's own paper (dashed) and tight "
                                 "(dotted) bound [deg]; y: fraction of runs [-].", "ECDF of max roll"),
        ("mc_measured_vs_bound.png", "Measured max |θ| against each run's bound [deg], one point per run and "
                                     "controller, for the paper (Theorem 1), L1 worst-case and tight bounds; points "
                                     "above the line y = x are violations (counted in each panel's title).",
         "measured against bound"),
        ("mc_convergence.png", "Convergence with the number of runs (log scale): running mean of max |θ| [deg] with "
                               "its 95 % interval (left); running probability of exceeding the paper's bound on |θ| "
                               "(and of falling, if any run fell) with 95 % Wilson intervals (right).", "convergence"),
    ]
    for name, cap, alt in figs:
        f = _figure(st, idx, name, cap, alt)
        if f is not None:
            b.add(f)
    worst = worst_runs_tables(st)
    if worst:
        b.add(Details(f"Worst runs ({', '.join(t.caption.split(':')[0] for t in worst)})", worst))
    b.heading(3, "Sensitivity", f"{a}-sensitivity")
    b.add(*sensitivity_tables(st))
    f = _figure(st, idx, "mc_sensitivity.png", "Sensitivity ranking: Spearman rank correlation [-] of each sampled "
                                               "input with max |θ| (left) and with peak |τ| (right), per controller, "
                                               "with 95 % intervals; red: positive, blue: negative.", "sensitivity")
    if f is not None:
        b.add(f)



# ----------------------------------------------------------------------------- sweeps


def _sweep_axis(st: Study) -> tuple[str, list[str]]:
    m = st.manifest
    axes = m.get("axes") if isinstance(m.get("axes"), dict) else {}
    kind = m.get("sweep_kind") or ("gains" if "gains" in str(m.get("mode")) else "param")
    return kind, list(axes)


def _fmt_values(vals: list, unit: str) -> str:
    vals = [v for v in vals if _float(v) is not None]
    if not vals:
        return DASH
    u = f" {unit}" if unit else ""
    if len(vals) <= 8:
        return "{" + ", ".join(fnum(v) for v in vals) + "}" + u
    return f"{len(vals)} values from {fnum(vals[0])} to {fnum(vals[-1])}{u}"


def sweep_description(st: Study) -> list:
    m = st.manifest
    t = st.tables["sweep.csv"]
    kind, axes = _sweep_axis(st)
    ax = m.get("axes") if isinstance(m.get("axes"), dict) else {}
    n_pts = t["point"].nunique()
    n_ctrl = t["controller"].nunique()
    runs = _float(m.get("runs")) or _float(t["runs"].iloc[0]) if "runs" in t.columns else _float(m.get("runs"))
    per = (f"{fint(runs)} sampled runs per point (the same runs at every point: common random numbers, seed "
           f"{m.get('seed')})" if runs and runs > 1 else "one deterministic run of the nominal scenario per point")
    if kind == "gains":
        kp = _fmt_values(ax.get("kp_Nm_rad", []), "N m/rad")
        kd = _fmt_values(ax.get("kd_Nms_rad", []), "N m s/rad")
        txt = (f"K_p × K_d gain map: K_p ∈ {kp}, K_d ∈ {kd}; {n_pts} grid points × {n_ctrl} controller"
               f"{'s' if n_ctrl != 1 else ''}, {per}.")
    else:
        key = m.get("key") or (axes[0] if axes else "?")
        unit = _key_unit(str(key))
        vals = ax.get(key, [])
        txt = (f"Sweep of {key} over {_fmt_values(vals, unit)}; {n_pts} values × {n_ctrl} controller"
               f"{'s' if n_ctrl != 1 else ''}, {per}.")
    return [P(txt)]


def _point_label(st: Study, r: pd.Series) -> str:
    kind, axes = _sweep_axis(st)
    if kind == "gains":
        return f"K_p = {fnum(r.get('kp_Nm_rad'))}, K_d = {fnum(r.get('kd_Nms_rad'))}"
    key = st.manifest.get("key") or (axes[0] if axes else None)
    if key and key in r.index:
        unit = _key_unit(str(key))
        return f"{key} = {fnum(r.get(key))}{' ' + unit if unit else ''}"
    return f"point {fint(r.get('point'))}"


def recommendation_table(st: Study) -> Table | None:
    rec = st.tables["recommended.csv"]
    if rec.empty:
        return None
    kind, axes = _sweep_axis(st)
    t = st.tables["sweep.csv"]
    rows = []
    for _, r in rec.iterrows():
        found = as_bool(r.get("found"))
        lim = []
        if _float(r.get("max_torque_Nm")) is not None and not math.isnan(_float(r.get("max_torque_Nm"))):
            lim.append(f"peak |τ| ≤ {fnum(r['max_torque_Nm'])} N m")
        if _float(r.get("max_roll_deg")) is not None and not math.isnan(_float(r.get("max_roll_deg"))):
            lim.append(f"max |θ| ≤ {fnum(r['max_roll_deg'])}°")
        if found:
            pt = _float(r.get("point"))
            src = t[(t["controller"] == r["controller"]) & (t["point"] == pt)] if pt is not None else t.iloc[0:0]
            if kind == "gains":
                what = f"K_p = {fnum(r.get('kp_Nm_rad'))} N m/rad, K_d = {fnum(r.get('kd_Nms_rad'))} N m s/rad"
            elif not src.empty:
                what = _point_label(st, src.iloc[0])
            else:
                what = f"point {fint(pt)}"
            rows.append([cell(Strong(str(r["controller"]))), cell("; ".join(lim) or "none (least peak torque)"),
                         cell(what, "ok"), cell(fnum(r.get("tau_peak_q95_Nm")), num=True),
                         cell(fnum(r.get("theta_max_q95_deg")), num=True), cell(str(r.get("reason", "")))])
        else:
            rows.append([cell(Strong(str(r["controller"]))), cell("; ".join(lim) or "none"),
                         cell("none found", "bad"), cell(DASH, "na"), cell(DASH, "na"),
                         cell(str(r.get("reason", "")))])
    return Table(["controller", "limits\n(95 % quantiles)", "recommended", "peak |τ| q95\n[N m]",
                  "max |θ| q95\n[deg]", "reason"], rows,
                 "Recommendation per controller: the stable, settling, fall-free grid point "
                 "meeting the limits with the least peak torque",
                 [["Quantiles are over the runs of a point (one run: its value)."]])


def sweep_verdict_table(st: Study) -> Table:
    t = st.tables["sweep.csv"]
    rows = []
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        stable = [as_bool(x) for x in g["upright_stable"]]
        n_uns = sum(1 for x in stable if x is False)
        fall = pd.to_numeric(g["fall_rate"], errors="coerce").fillna(0)
        n_fall = int(((fall > 0) & pd.Series([x is not False for x in stable], index=g.index)).sum())
        settles = g["settles_in_run"].map(as_bool) if "settles_in_run" in g.columns else None
        n_nosettle = int(sum(1 for x in settles if x is False)) if settles is not None else 0
        viol = []
        for fam in ("paper", "l1", "tight"):
            c = f"theta_{fam}_violation_rate"
            if c in g.columns:
                viol.append(int((pd.to_numeric(g[c], errors="coerce").fillna(0) > 0).sum()))
            else:
                viol.append(None)
        ok = len(g) - n_uns - n_fall - n_nosettle
        rows.append([cell(Strong(n)), cell(str(len(g)), num=True), cell(str(max(ok, 0)), "ok", num=True),
                     cell(str(n_fall), "bad" if n_fall else "", num=True),
                     cell(str(n_uns), "bad" if n_uns else "", num=True),
                     cell(str(n_nosettle), "warn" if n_nosettle else "", num=True)]
                    + [cell(DASH if v is None else str(v), "bad" if v else "", num=True) for v in viol])
    return Table(["controller", "points", "stay up", "fall", "unstable\nupright", "do not settle\nin the run",
                  "exceeding the\npaper bound on |θ|", "… the L1\nbound", "… the tight\nbound"], rows,
                 "Grid points by outcome (unstable uprights in the linearised loop are not scored)")


def pareto_table(st: Study, limit: int = 12) -> Table | None:
    t = st.tables["sweep.csv"]
    rows = []
    for n in dict.fromkeys(t["controller"]):
        g = t[(t["controller"] == n)]
        g = g[[as_bool(x) is True for x in g["upright_stable"]]]
        g = g[pd.to_numeric(g["fall_rate"], errors="coerce").fillna(1) == 0]
        g = g.dropna(subset=["tau_peak_q95_Nm", "theta_max_q95_rad"])
        if g.empty:
            continue
        g = g.sort_values(["tau_peak_q95_Nm", "theta_max_q95_rad"])
        best = math.inf
        front = []
        for _, r in g.iterrows():
            if r["theta_max_q95_rad"] < best:
                front.append(r)
                best = r["theta_max_q95_rad"]
        for r in front[:limit]:
            rows.append([cell(Strong(n)), cell(_point_label(st, r)), cell(fnum(r["tau_peak_q95_Nm"]), num=True),
                         cell(fdeg(r["theta_max_q95_rad"]), num=True),
                         cell(fnum(r.get("ratio_measured_paper_q95"), 3), num=True),
                         cell(str(r.get("verdict", DASH)))])
        if len(front) > limit:
            rows.append([cell(Strong(n)), cell(f"… and {len(front) - limit} more non-dominated points"), cell(""),
                         cell(""), cell(""), cell("")])
    if not rows:
        return None
    grid = "grid point\n(K_p [N m/rad], K_d [N m s/rad])" if _sweep_axis(st)[0] == "gains" else "grid point"
    return Table(["controller", grid, "peak |τ| q95\n[N m]", "max |θ| q95\n[deg]",
                  "measured / paper\nbound, q95 [-]", "verdict"], rows,
                 "Non-dominated grid points (no other stable, fall-free point has both less "
                 "torque and less roll), by increasing torque")


def sizing_table(st: Study) -> Table | None:
    z = st.table("sizing.csv")
    if z is None or z.empty:
        return None
    rows = []
    for _, r in z.iterrows():
        key = str(r.get("key", st.manifest.get("key", "")))
        unit = _key_unit(key)
        u = f" {unit}" if unit else ""
        found = as_bool(r.get("found"))
        if found:
            shown = as_bool(r.get("demonstrated_95"))
            rows.append([cell(Strong(str(r["controller"]))), cell(f"P(fall) ≤ {fpct(r.get('max_fall_probability'))}"),
                         cell(f"{key} = {fnum(r.get('value'))}{u}", "ok" if shown else "warn"),
                         cell(f"{fpct(r.get('fall_rate'))} [{fpct(r.get('fall_rate_low'))}, "
                              f"{fpct(r.get('fall_rate_high'))}]", num=True),
                         cell(fint(r.get("runs")), num=True), cell(str(r.get("reason", ""))),
                         ])
        else:
            rows.append([cell(Strong(str(r["controller"]))), cell(f"P(fall) ≤ {fpct(r.get('max_fall_probability'))}"),
                         cell("none on the grid", "bad"), cell(DASH, "na"), cell(fint(r.get("runs")), num=True),
                         cell(str(r.get("reason", "")))])
    return Table(["controller", "requirement", "smallest sufficient value", "P(fall) there\n[95 % interval]",
                  "runs", "reason"], rows, "Sizing: the smallest swept value from which on the fall probability stays "
                                           "within the requirement")


def other_tables(st: Study, limit: int = 40) -> list[Table]:
    """CSV tables this version of the report does not know, shown as they are."""
    out = []
    for name, t in st.tables.items():
        if name in KNOWN_TABLES:
            continue
        rows = []
        for _, r in t.head(limit).iterrows():
            rows.append([cell(fnum(v) if _float(v) is not None and not isinstance(v, bool) else
                              (DASH if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)))
                         for v in r.tolist()])
        more = [[f"First {limit} of {len(t)} rows; the rest is in {name}."]] if len(t) > limit else []
        out.append(Table([str(c) for c in t.columns], rows, f"{name} (shown as written; no description known to "
                                                            f"this version of the report)", more))
    return out


def _glance_sweep(st: Study) -> list[list[Inline]]:
    items: list[list[Inline]] = [sweep_description(st)[0].parts]
    t = st.tables["sweep.csv"]
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        n_uns = sum(1 for x in g["upright_stable"] if as_bool(x) is False)
        if n_uns:
            items.append([Strong(n), f": {n_uns} of {len(g)} grid points have an unstable upright (not scored)."])
    rec = st.tables["recommended.csv"]
    kind, _ = _sweep_axis(st)
    for _, r in rec.iterrows():
        if as_bool(r.get("found")):
            if kind == "gains":
                what = f"K_p = {fnum(r.get('kp_Nm_rad'))} N m/rad, K_d = {fnum(r.get('kd_Nms_rad'))} N m s/rad"
            else:
                src = t[(t["controller"] == r["controller"]) & (t["point"] == _float(r.get("point")))]
                what = _point_label(st, src.iloc[0]) if not src.empty else f"point {fint(r.get('point'))}"
            items.append([Strong(str(r["controller"])), f": recommended {what} (peak |τ| q95 "
                                                        f"{fnum(r.get('tau_peak_q95_Nm'))} N m, max |θ| q95 "
                                                        f"{fnum(r.get('theta_max_q95_deg'))}°)."])
        else:
            items.append([Strong(str(r["controller"])), f": no recommendation; {r.get('reason', '')}."])
    return items


def sweep_warnings(st: Study) -> list:
    t = st.tables["sweep.csv"]
    items: list[list[Inline]] = []
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        label = (lambda r: _point_label(st, r))
        uns = g[[as_bool(x) is False for x in g["upright_stable"]]]
        if not uns.empty:
            items.append([Tag(n, "bad"), f": {len(uns)} of {len(g)} grid points have an unstable upright in the "
                                         f"linearised loop (not scored): "
                                         + "; ".join(label(r) for _, r in uns.head(8).iterrows())
                                         + (" …" if len(uns) > 8 else "") + "."])
        stable = g[[as_bool(x) is not False for x in g["upright_stable"]]]
        falls = stable[pd.to_numeric(stable["fall_rate"], errors="coerce").fillna(0) > 0]
        if not falls.empty:
            items.append([Tag(n, "bad"), f": falls at {len(falls)} stable grid point(s): "
                                         + "; ".join(f"{label(r)} (fall rate {fpct(r['fall_rate'])})"
                                                     for _, r in falls.head(8).iterrows())
                                         + (" …" if len(falls) > 8 else "") + "."])
        if "settles_in_run" in g.columns:
            slow = stable[[as_bool(x) is False for x in stable["settles_in_run"]]]
            if not slow.empty:
                items.append([Tag(n, "warn"), f": {len(slow)} grid point(s) do not settle within the run (the "
                                              f"automatic settle time reaches the duration; not recommended): "
                                              + "; ".join(label(r) for _, r in slow.head(8).iterrows()) + "."])
    if not items:
        return [P("No warnings: every grid point has a stable upright, settles within the run and stays up.",
                  cls="ok")]
    return [Bullets(items)]


def sweep_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    kind, _ = _sweep_axis(st)
    b.heading(3, "Sweep", f"{a}-sweep")
    b.add(*sweep_description(st))
    b.add(*_notes(st, "sweep_notes.txt"))
    rt = recommendation_table(st)
    if rt is not None:
        b.add(rt)
    b.add(sweep_verdict_table(st))
    pt = pareto_table(st)
    if pt is not None:
        b.add(pt)
    zt = sizing_table(st)
    if zt is not None:
        b.add(zt)
    runs = _float(st.manifest.get("runs"))
    per = f"{fint(runs)} runs per point" if runs and runs > 1 else "one deterministic run per point"
    for n in _controllers(st):
        name = f"sweep_{n}.png"
        if kind == "gains":
            cap = (f"{n}: K_p × K_d maps ({per}) of the measured max |θ| (95 % quantile) [deg], the paper's "
                   "Theorem 1 bound [deg], the tight bound [deg], the ratio measured / paper bound [-] (contour "
                   "at 1), peak |τ| (95 % quantile) [N m] and the share of runs exceeding the paper's bound [-]. "
                   "Hatched cells: upright unstable in the linearised loop (not scored); star: the scenario's own "
                   "gains.")
        else:
            cap = (f"{n}: against the swept value ({per}): max |θ| measured and the three bounds [deg]; peak and RMS "
                   "torque [N m]; fall rate with its 95 % Wilson interval [-]; share of runs exceeding each bound on "
                   "|θ| [-]. Grey: upright unstable.")
        f = _figure(st, idx, name, cap, f"sweep map {n}")
        if f is not None:
            b.add(f)
    f = _figure(st, idx, "pareto.png", "Roll against torque over the sweep: 95 % quantile of max |θ| after the "
                                       "settle time [deg] against the 95 % quantile of peak |τ| [N m] for the "
                                       "stable, fall-free points of each controller; the non-dominated points are "
                                       "joined and labelled " + ("K_p/K_d." if kind == "gains" else
                                                                 "with the swept value."), "Pareto plot")
    if f is not None:
        b.add(f)
    b.heading(3, "Warnings", f"{a}-warnings")
    b.add(*sweep_warnings(st))



# ----------------------------------------------------------------------------- provenance


KNOWN_MANIFEST = {"tool", "format_version", "kind", "mode", "tool_version", "command", "created_utc", "wall_time_s",
                  "versions", "platform", "scenario_file", "scenario_sha256", "runs", "seed", "plan", "workers",
                  "simulation_wall_time_s", "reservoir_runs", "sweep_kind", "key", "axes", "controllers", "files"}


def provenance_table(st: Study) -> Table:
    m = st.manifest
    rows = [row("output directory", Code(str(st.path.resolve())))]
    rows.append(row("command", Code(str(m.get("command", DASH)))))
    mode = {"deterministic": "simulate (deterministic)", "montecarlo": "simulate (Monte Carlo)"}.get(
        str(m.get("mode")), f"{m.get('kind')} ({m.get('mode')})" if m.get("mode") else str(m.get("kind")))
    rows.append(row("kind", mode))
    rows.append(row("created", fdate(m.get("created_utc"))))
    rows.append(row("escooter version", f"{m.get('tool_version', DASH)} (output format {m.get('format_version')})"))
    rows.append(row("scenario file", Code(str(m.get("scenario_file", DASH)))))
    rows.append(row("scenario SHA-256", Code(str(m.get("scenario_sha256", DASH)))))
    if st.kind == "deterministic":
        rows.append(row("seed / runs", "none: one deterministic run per controller"))
    else:
        seed = m.get("seed")
        rows.append(row("seed", DASH + " (no random sampling)" if seed is None else str(seed)))
        if "runs" in m:
            rows.append(row("runs" + (" per grid point" if st.kind == "sweep" else ""), fint(m.get("runs"))))
    if m.get("plan"):
        rows.append(row("sampling plan", str(m.get("plan"))))
    if "reservoir_runs" in m:
        rows.append(row("runs stored for the envelope figure", fint(m.get("reservoir_runs"))))
    if "workers" in m:
        rows.append(row("worker processes", fint(m.get("workers"))))
    wt = [f"{fnum(m.get('wall_time_s'), 3)} s in total"] if m.get("wall_time_s") is not None else []
    if m.get("simulation_wall_time_s") is not None:
        wt.append(f"{fnum(m.get('simulation_wall_time_s'), 3)} s simulating")
    if wt:
        rows.append(row("wall time", ", ".join(wt)))
    v = m.get("versions")
    if isinstance(v, dict) and v:
        rows.append(row("Python and libraries", ", ".join(f"{k} {val}" for k, val in v.items())))
    if m.get("platform"):
        rows.append(row("platform", str(m.get("platform"))))
    for k in m:
        if k not in KNOWN_MANIFEST:
            val = m[k]
            rows.append(row(k.replace("_", " "), json.dumps(val, default=str) if isinstance(val, (dict, list))
                            else str(val)))
    files = m.get("files") or []
    if files:
        rows.append(row("files", ", ".join(files)))
    for r in rows:
        for c in r:
            c.num = False
    return Table(["", "from manifest.json"], rows, "Provenance (as recorded in manifest.json when the directory was "
                                                   "written)")


# ----------------------------------------------------------------------------- one study


KIND_WORDS = {"deterministic": "deterministic simulation", "montecarlo": "Monte Carlo study", "sweep": "sweep"}


def study_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    words = KIND_WORDS[st.kind]
    if st.kind == "sweep":
        kind, _ = _sweep_axis(st)
        words = "gain sweep (K_p × K_d)" if kind == "gains" else f"parameter sweep ({st.manifest.get('key')})"
    b.heading(2, f"{idx}. {st.title}: {words}", a)
    b.add(P("Directory ", Code(str(st.path)), f", written {fdate(st.manifest.get('created_utc'))} by ",
            Code(str(st.manifest.get("command", "escooter"))), "."))
    glance = (_glance_det(st) if st.kind == "deterministic" else
              _glance_mc(st) + _glance_det(st, True)[1:] if st.kind == "montecarlo" else _glance_sweep(st))
    b.add(Bullets(glance, cls="glance"))
    b.heading(3, "Scenario", f"{a}-scenario")
    if st.scenario is not None:
        b.add(*scenario_sentences(st.scenario))
        b.add(parameter_table(st.scenario))
        if st.kind == "montecarlo":
            b.add(*uncertainty_blocks(st.scenario, st.manifest))
        if st.kind == "sweep":
            b.add(P("The sweep changes the swept values of this scenario; all else is as listed."))
    if st.kind == "deterministic":
        deterministic_section(st, idx, b)
    elif st.kind == "montecarlo":
        montecarlo_section(st, idx, b)
        deterministic_section(st, idx, b, nominal=True)
    else:
        sweep_section(st, idx, b)
    others = other_tables(st)
    if others:
        b.heading(3, "Other tables", f"{a}-tables")
        b.add(*others)
    extra = sorted(n for n in st.images if n not in _used_images(b, st))
    if extra:
        b.heading(3, "Other figures", f"{a}-other")
        for n in extra:
            f = _figure(st, idx, n, f"Figure file {n} of this directory (no description known to this version of "
                                    f"the report).", n)
            if f is not None:
                b.add(f)
    b.heading(3, "Provenance", f"{a}-provenance")
    b.add(provenance_table(st))


def _used_images(b: Builder, st: Study) -> set[str]:
    used = set()

    def walk(blocks):
        for x in blocks:
            if isinstance(x, Figure) and x.path.parent == st.path:
                used.add(x.path.name)
            elif isinstance(x, Details):
                walk(x.blocks)

    walk(b.blocks)
    return used


def reading_guide() -> list:
    return [
        Bullets([
            ["θ: roll angle, dθ/dt: roll rate, τ: balancing torque; angles in degrees. K_p [N m/rad] and K_d "
             "[N m s/rad]: the PD gains; PD uses roll and roll rate only, FL-PD also cancels the gravity and "
             "centrifugal terms with the controller's estimates (Lin, Jafari, Liu 2024)."],
            ["Bounds: the paper's Theorem 1 (|θ|) and Lemma 1 (|dθ/dt|); the L1 worst-case bound; the tight "
             "fixed-point bound. Each uses a supremum of the disturbance: a posteriori (along the simulated run) or "
             "a priori (|sin θ| ≤ 1, known before the run)."],
            ["Verdicts: ", Strong("held"), " (measured peak ≤ bound), ", Strong("VIOLATED"),
             " (measured peak > bound), ", Strong("assumptions not met"), " (e.g. sensor noise, sampled-data "
             "control or an unstable upright: the bound is reported but is no guarantee), ", Strong("not available"),
             " (no finite bound exists). Margin = bound − measured."],
            ["Monte Carlo probabilities carry 95 % Wilson intervals; quantiles (5 %, median, 95 %, 99 %) are over "
             "the runs."],
        ]),
    ]


# ============================================================================ rendering: HTML


CSS = """
:root { --fg:#1c2430; --muted:#56606b; --line:#d8dee4; --head:#eef2f6; --ok:#1a7f37; --bad:#b42318;
        --warn:#8a5a00; --warnbg:#fff6e0; --badbg:#fdecea; --accent:#0b5cad; }
* { box-sizing: border-box; }
html { background: #f4f6f8; }
body { margin: 0; color: var(--fg); font: 15px/1.55 system-ui, -apple-system, "Segoe UI", Roboto,
       "Noto Sans", "DejaVu Sans", "Liberation Sans", Arial, sans-serif; }
main { max-width: 1240px; margin: 0 auto; padding: 28px 36px 80px; background: #fff;
       box-shadow: 0 0 0 1px var(--line); }
h1 { font-size: 30px; margin: 0 0 4px; }
h2 { font-size: 23px; margin: 56px 0 8px; padding-bottom: 6px; border-bottom: 2px solid var(--line); }
h3 { font-size: 18px; margin: 34px 0 8px; color: #24303c; }
p { margin: 8px 0; max-width: 78em; }
.sub { color: var(--muted); margin-top: 0; }
a { color: var(--accent); }
code { font-family: ui-monospace, "DejaVu Sans Mono", "Liberation Mono", Menlo, monospace; font-size: 0.88em;
       background: #f1f3f5; padding: 1px 5px; border-radius: 3px; overflow-wrap: anywhere; }
ul { margin: 8px 0; padding-left: 24px; }
ul.glance { background: #f2f7fc; border-left: 4px solid var(--accent); padding: 10px 16px 10px 34px;
            border-radius: 0 4px 4px 0; }
nav.toc { background: #f8fafb; border: 1px solid var(--line); border-radius: 4px; padding: 8px 20px;
          margin: 16px 0; }
nav.toc ul { list-style: none; padding-left: 0; margin: 4px 0; }
nav.toc ul ul { padding-left: 22px; margin: 0 0 6px; }
nav.toc ul ul li { display: inline-block; margin: 0 18px 0 0; }
nav.toc li { margin: 2px 0; }
.tablewrap { overflow-x: auto; margin: 12px 0 18px; }
table { border-collapse: collapse; font-size: 13.5px; }
th, td { border-bottom: 1px solid var(--line); padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: var(--head); font-weight: 600; border-bottom: 2px solid #c5ced6; white-space: nowrap; }
tbody tr:nth-child(even) td { background: #fafbfc; }
td.nw { white-space: nowrap; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.ok, p.ok, b.ok { color: var(--ok); }
b.bad { color: var(--bad); } b.warn { color: var(--warn); } b.na { color: var(--muted); font-weight: 600; }
p.tcap { font-weight: 600; margin: 0 0 6px; color: #24303c; font-size: 13.5px; }
td.bad { color: var(--bad); background: var(--badbg) !important; }
td.warn { color: var(--warn); background: var(--warnbg) !important; }
td.na { color: var(--muted); }
.tnote { font-size: 13px; color: var(--muted); margin: 4px 0 0; max-width: 90em; }
figure { margin: 18px 0 28px; }
figure img { display: block; max-width: 100%; height: auto; border: 1px solid var(--line); }
figcaption { font-size: 13.5px; color: var(--muted); margin-top: 6px; max-width: 78em; }
figcaption b { color: var(--fg); }
details { margin: 8px 0 16px; }
summary { cursor: pointer; color: var(--accent); }
footer { margin-top: 48px; font-size: 13px; color: var(--muted); border-top: 1px solid var(--line);
         padding-top: 8px; }
@media print {
  html { background: #fff; } main { max-width: none; box-shadow: none; padding: 0; }
  figure, .tablewrap { break-inside: avoid; } h2, h3 { break-after: avoid; }
}
"""

# Counts the images that actually decoded; an automated browser check reads the counts back
# from the body's data attributes (chromium --dump-dom). Inline, no external script.
LOAD_SCRIPT = """
window.addEventListener("load", function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) { ok++; } }
  document.body.setAttribute("data-images", String(imgs.length));
  document.body.setAttribute("data-images-loaded", String(ok));
  document.body.setAttribute("data-report-ready", "1");
});
"""

CSP = ("default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'; "
       "base-uri 'none'; form-action 'none'")


def _h(text: str) -> str:
    return html.escape(text, quote=True)


def html_inline(parts: list[Inline]) -> str:
    out = []
    for p in parts:
        if isinstance(p, Code):
            out.append(f"<code>{_h(p.text)}</code>")
        elif isinstance(p, Strong):
            out.append(f"<b>{_h(p.text)}</b>")
        elif isinstance(p, Link):
            out.append(f'<a href="#{_h(p.anchor)}">{_h(p.text)}</a>')
        elif isinstance(p, Br):
            out.append("<br>")
        elif isinstance(p, Tag):
            out.append(f'<b class="{_h(p.cls)}">{_h(p.text)}</b>' if p.cls else f"<b>{_h(p.text)}</b>")
        else:
            out.append(_h(str(p)))
    return "".join(out)


def _data_uri(p: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode("ascii")


def html_block(b) -> str:
    if isinstance(b, Heading):
        return f'<h{b.level} id="{_h(b.anchor)}">{_h(b.text)}</h{b.level}>'
    if isinstance(b, Para):
        cls = f' class="{b.cls}"' if b.cls else ""
        return f"<p{cls}>{html_inline(b.parts)}</p>"
    if isinstance(b, Bullets):
        cls = f' class="{b.cls}"' if b.cls else ""
        return f"<ul{cls}>" + "".join(f"<li>{html_inline(i)}</li>" for i in b.items) + "</ul>"
    if isinstance(b, Pre):
        return f"<pre>{_h(b.text)}</pre>"
    if isinstance(b, Table):
        head = "".join(f"<th>{_h(h).replace(chr(10), '<br>')}</th>" for h in b.headers)
        body = []
        for r in b.rows:
            tds = []
            for c in r:
                short = not c.num and len(html_inline(c.parts)) <= 24 and not any(isinstance(x, Br) for x in c.parts)
                classes = " ".join(x for x in (c.cls, "num" if c.num else "", "nw" if short else "") if x)
                tds.append(f"<td{f' class={chr(34)}{classes}{chr(34)}' if classes else ''}>{html_inline(c.parts)}</td>")
            body.append("<tr>" + "".join(tds) + "</tr>")
        cap = f'<p class="tcap">Table {b.number}. {_h(b.caption)}</p>' if b.caption else ""
        notes = "".join(f'<p class="tnote">{html_inline(n)}</p>' for n in b.notes)
        return (f'<div class="tablewrap" id="table{b.number}">{cap}<table><thead><tr>{head}</tr></thead>'
                f'<tbody>{"".join(body)}</tbody></table>{notes}</div>')
    if isinstance(b, Figure):
        size = f' width="{b.width}" height="{b.height}"' if b.width and b.height else ""
        return (f'<figure id="fig{b.number}"><img src="{_data_uri(b.path)}" alt="{_h(b.alt)}"{size}>'
                f"<figcaption><b>Figure {b.number}.</b> {_h(b.caption)}</figcaption></figure>")
    if isinstance(b, Details):
        return f"<details><summary>{_h(b.summary)}</summary>" + "".join(html_block(x) for x in b.blocks) + \
            "</details>"
    raise TypeError(type(b))


def render_html(title: str, intro: list, toc: list[tuple[int, str, str]], blocks: list, footer: str) -> str:
    items = []
    open_sub = False
    for level, text, anchor in toc:
        if level == 2:
            if open_sub:
                items.append("</ul></li>")
                open_sub = False
            items.append(f'<li><a href="#{_h(anchor)}">{_h(text)}</a>')
            items.append("<ul>")
            open_sub = True
        else:
            items.append(f'<li><a href="#{_h(anchor)}">{_h(text)}</a></li>')
    if open_sub:
        items.append("</ul></li>")
    toc_html = f'<nav class="toc" id="contents"><b>Contents</b><ul>{"".join(items)}</ul></nav>'
    body = "\n".join(html_block(b) for b in blocks)
    intro_html = "\n".join(html_block(b) for b in intro)
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f'<meta name="generator" content="escooter {_h(__version__)}">\n'
        f"<title>{_h(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n"
        f"{intro_html}\n{toc_html}\n{body}\n<footer>{_h(footer)}</footer>\n</main>\n"
        f"<script>{LOAD_SCRIPT}</script>\n</body>\n</html>\n"
    )


# ============================================================================ rendering: Markdown


def _md_line(t: str) -> str:
    """Escape what would make a line a heading, quote or list item."""
    return re.sub(r"^([#>+\-]|\d+\.)(\s)", r"\\\1\2", t)


def _md_escape(text: str, in_table: bool = False, line_start: bool = False) -> str:
    t = text.replace("\\", "\\\\").replace("*", "\\*").replace("`", "\\`").replace("<", "&lt;")
    if line_start and not in_table:
        t = _md_line(t)
    if in_table:
        t = t.replace("|", "\\|").replace("\n", " ")
    return t


def md_inline(parts: list[Inline], in_table: bool = False) -> str:
    out = []
    for p in parts:
        if isinstance(p, Code):
            txt = p.text.replace("|", "\\|") if in_table else p.text
            fence = "``" if "`" in txt else "`"
            out.append(f"{fence}{txt}{fence}")
        elif isinstance(p, (Strong, Tag)):
            out.append(f"**{_md_escape(p.text, in_table)}**")
        elif isinstance(p, Link):
            out.append(f"[{_md_escape(p.text, in_table)}](#{p.anchor})")
        elif isinstance(p, Br):
            out.append("<br>" if in_table else "  \n")
        else:
            out.append(_md_escape(str(p), in_table))
    return "".join(out)


def md_block(b, files_dir: str) -> str:
    if isinstance(b, Heading):
        return f'<a id="{b.anchor}"></a>\n\n{"#" * b.level} {_md_escape(b.text)}'
    if isinstance(b, Para):
        return _md_line(md_inline(b.parts))
    if isinstance(b, Bullets):
        return "\n".join(f"- {_md_line(md_inline(i))}" for i in b.items)
    if isinstance(b, Pre):
        return f"```\n{b.text}\n```"
    if isinstance(b, Table):
        lines = []
        if b.caption:
            lines.append(f"**Table {b.number}.** {_md_escape(b.caption)}\n")
        lines.append("| " + " | ".join(_md_escape(h.replace("\n", " "), True) or " " for h in b.headers) + " |")
        lines.append("|" + "|".join("---:" if any(r[i].num for r in b.rows if i < len(r)) else "---"
                                    for i in range(len(b.headers))) + "|")
        for r in b.rows:
            cells = []
            for c in r:
                txt = md_inline(c.parts, True)
                if c.cls == "bad" and txt and not txt.startswith("**"):
                    txt = f"**{txt}**"
                cells.append(txt)
            lines.append("| " + " | ".join(cells) + " |")
        for n in b.notes:
            lines.append("\n" + _md_line(md_inline(n)))
        return "\n".join(lines)
    if isinstance(b, Figure):
        link = quote(f"{files_dir}/{b.md_name}")
        return f"![{_md_escape(b.alt)}]({link})\n\n*Figure {b.number}.* {_md_escape(b.caption)}"
    if isinstance(b, Details):
        return f"**{_md_escape(b.summary)}**\n\n" + "\n\n".join(md_block(x, files_dir) for x in b.blocks)
    raise TypeError(type(b))


def render_md(intro: list, toc: list[tuple[int, str, str]], blocks: list, files_dir: str, footer: str) -> str:
    parts = [md_block(b, files_dir) for b in intro]
    toc_lines = ["**Contents**", ""]
    for level, text, anchor in toc:
        indent = "  " * (level - 2)
        toc_lines.append(f"{indent}- [{_md_escape(text)}](#{anchor})")
    parts.append("\n".join(toc_lines))
    parts += [md_block(b, files_dir) for b in blocks]
    parts.append(f"---\n\n{_md_escape(footer, line_start=True)}")
    return "\n\n".join(parts) + "\n"


# ============================================================================ writing


def _figures(blocks: list) -> list[Figure]:
    out = []
    for b in blocks:
        if isinstance(b, Figure):
            out.append(b)
        elif isinstance(b, Details):
            out += _figures(b.blocks)
    return out


def _paths(out: Path) -> tuple[Path, Path, Path]:
    md = out.with_suffix(".md")
    files = out.with_name(f"{out.stem}_files")
    return out, md, files


def _check_out(out: Path, force: bool) -> tuple[Path, Path, Path]:
    if out.suffix.lower() not in (".html", ".htm"):
        raise OutputError(f"--out {out}: the report is HTML; give a file name ending in .html "
                          f"(the Markdown twin is written beside it)")
    html_p, md_p, files_p = _paths(out)
    for p, kind in ((html_p, "file"), (md_p, "file"), (files_p, "dir")):  # the checks of every output
        check_path(p, "--out", kind, force=True, replaceable=lambda _: None)
    if html_p.exists() and html_p.is_dir():
        raise OutputError(f"--out {out}: is a directory; give the HTML file to write")
    if out.parent.exists() and not out.parent.is_dir():
        raise OutputError(f"--out {out}: {out.parent} is not a directory")
    existing = [p for p in (html_p, md_p, files_p) if p.exists()]
    if existing and not force:
        raise OutputError(f"--out {out}: {', '.join(str(p) for p in existing)} already exist"
                          f"{'s' if len(existing) == 1 else ''}; add --force to overwrite")
    if md_p.exists() and md_p.is_dir():
        raise OutputError(f"--out {out}: {md_p} is a directory; refusing to replace it")
    if files_p.exists():
        if not files_p.is_dir():
            raise OutputError(f"--out {out}: {files_p} exists and is not a directory; refusing to replace it")
        foreign = [p.name for p in files_p.iterdir() if not (p.is_file() and p.suffix.lower() in (".png", ".svg"))]
        if foreign:
            raise OutputError(f"--out {out}: {files_p} holds more than report figures ({', '.join(foreign[:3])}); "
                              f"refusing to replace it (choose another --out)")
    return html_p, md_p, files_p


def _commit(html_text: str, md_text: str, figures: list[Figure], html_p: Path, md_p: Path, files_p: Path,
            force: bool = True) -> None:
    """Write everything into temporary siblings, then rename into place (HTML last).

    Earlier versions are moved aside first and put back if any step fails (or on Ctrl-C),
    so the result is either the whole new report or the old one untouched (see
    :class:`escooter_cli.outputs.Staging`).
    """
    with Staging("--out", [(files_p, "dir"), (md_p, "file"), (html_p, "file")], force=force,
                 replaceable=lambda _: None) as st:
        with st.writing():
            for f in figures:
                shutil.copyfile(f.path, st.tmp(files_p) / f.md_name)
            st.tmp(md_p).write_text(md_text, encoding="utf-8")
            st.tmp(html_p).write_text(html_text, encoding="utf-8")
        st.commit()


def build_report(dirs: list[Path], out: Path, force: bool = False) -> list[Path]:
    """Write the HTML report of the study output directories ``dirs`` to ``out`` and its
    Markdown twin beside it; return the paths written (HTML, Markdown, figure folder).

    Raises OutputError (nothing written) when a directory is not a readable study output
    or ``out`` exists and ``force`` is not given.
    """
    if not dirs:
        raise OutputError("report: give at least one output directory of escooter simulate or sweep")
    out = Path(out)
    html_p, md_p, files_p = _check_out(out, force)
    seen: dict[Path, None] = {}
    for d in dirs:
        seen.setdefault(Path(d).resolve() if Path(d).exists() else Path(d), None)
    studies = [load_study(Path(d)) for d in seen]
    for st in studies:
        if html_p.parent.resolve() == st.path.resolve():
            raise OutputError(f"--out {out}: inside the study output {st.path}, which escooter replaces whole "
                              f"when the study is run again; write the report elsewhere")

    b = Builder()
    for i, st in enumerate(studies, 1):
        try:
            study_section(st, i, b)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, ZeroDivisionError) as exc:
            # content that parsed but does not fit what escooter writes (edited by hand, or damaged)
            raise _fail(st.path, f"unexpected content, cannot report it ({type(exc).__name__}: {exc})") from None
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    if len(studies) == 1:
        title = f"{studies[0].title}: escooter report"
    else:
        title = f"escooter report: {len(studies)} studies"
    intro: list = [Heading(1, title, "top")]
    listing = []
    for i, st in enumerate(studies, 1):
        listing.append([Link(f"{i}. {st.title}", f"s{i}"), f" ({KIND_WORDS[st.kind]}, ", Code(str(st.path)), ")"])
    intro.append(Para([f"Generated {now} by escooter {__version__} from {len(studies)} output "
                       f"director{'y' if len(studies) == 1 else 'ies'}. Balance of riderless electric scooters "
                       "under PD and feedback-linearised PD control, with the theoretical bounds of Lin, Jafari and "
                       "Liu (2024), \u201cDynamic Modeling and Stability Analysis of Balancing in Riderless Electric "
                       "Scooters\u201d."], "sub"))
    intro.append(Bullets(listing))
    intro.append(Heading(3, "How to read this report", "guide"))
    intro += reading_guide()
    footer = (f"Report written by escooter {__version__} on {now}. Every number is read from the files of the "
              f"listed directories (manifest.json, scenario.resolved.yaml, CSV tables, figures) or derived directly "
              f"from them (margins, counts, non-dominated points); nothing is simulated again.")
    html_text = render_html(title, intro, b.toc, b.blocks, footer)
    md_text = render_md(intro, b.toc, b.blocks, files_p.name, footer)
    figures = _figures(b.blocks)
    _commit(html_text, md_text, figures, html_p, md_p, files_p, force)
    return [html_p, md_p, files_p]
