"""Reading and checking study output directories.

:func:`load_study` reads ``manifest.json``, ``scenario.resolved.yaml``, the CSV tables and
the figures of one directory and refuses, with an :class:`~escooter_cli.errors.OutputError`
naming the file, whatever does not fit what escooter writes: a manifest of another tool or
a newer format or with entries of the wrong type, a scenario that does not validate, a
table with missing columns, text in numeric columns or rows missing (cross-checked with
the manifest), a figure that does not decode. Everything the sections read has passed
these checks.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import pandas as pd
import yaml

from .. import __version__, readers
from ..errors import OutputError, ScenarioError
from ..outputs import FORMAT_VERSION, MANIFEST, TOOL


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@dataclass
class Image:
    """A figure file of a study, read and checked once: the report embeds these bytes."""

    path: Path
    data: bytes
    width: int
    height: int


@dataclass
class Study:
    path: Path
    manifest: dict
    kind: str  # deterministic | montecarlo | sweep | tune | stability | recover
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    scenario: dict | None = None
    texts: dict[str, str] = field(default_factory=dict)
    images: dict[str, Image] = field(default_factory=dict)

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
    "tune.csv": ("controller", "design", "phase", "kp_Nm_rad", "kd_Nms_rad", "step_check", "feasible",
                 "objective_Nm", "theta_max_quantile_rad", "on_path", "path_step", "chosen"),
    "certificate.csv": ("controller", "found", "certified", "kp_Nm_rad", "kd_Nms_rad", "verify_runs", "violations",
                        "allowed_violations", "upper_bound", "power", "verdict"),
    "rare_events.csv": ("controller", "event", "threshold", "probability", "cov", "ci_low", "ci_high", "resolved",
                        "probability_below", "runs", "levels"),
    "rare_levels.csv": ("controller", "event", "level", "threshold", "probability"),
    "eigenvalues.csv": ("speed_m_s", "mode", "real_1_s", "imag_rad_s", "stable"),
    "stability_summary.csv": ("quantity", "value"),
    "recover.csv": ("controller", "direction_deg", "radius_ok_deg", "radius_fail_deg", "theta0_ok_deg",
                    "theta_dot0_ok_deg_s", "censored"),
    "recover_summary.csv": ("controller", "upright_stable", "lean_ok_pos_deg", "lean_fail_pos_deg", "lean_ok_neg_deg",
                            "lean_fail_neg_deg", "rate_ok_pos_deg_s", "rate_ok_neg_deg_s", "resolution_deg"),
}


NUMERIC_COLUMNS: dict[str, tuple[str, ...]] = {
    "summary.csv": ("theta_max_rad", "theta_dot_max_rad_s", "tau_peak_Nm"),
    "bounds.csv": ("bound", "measured"),
    "mc_summary.csv": ("n", "mean"),
    "sensitivity.csv": ("spearman",),
    "runs.csv": ("run", "theta_max_rad"),
    "sweep.csv": ("point", "theta_max_q95_rad", "tau_peak_q95_Nm", "fall_rate"),
    "tune.csv": ("design", "kp_Nm_rad", "kd_Nms_rad", "objective_Nm", "theta_max_quantile_rad", "path_step"),
    "certificate.csv": ("kp_Nm_rad", "kd_Nms_rad", "verify_runs", "violations", "allowed_violations",
                        "upper_bound", "power"),
    "rare_events.csv": ("threshold", "probability", "cov", "ci_low", "ci_high", "probability_below", "runs",
                        "levels"),
    "rare_levels.csv": ("level", "threshold", "probability"),
    "eigenvalues.csv": ("speed_m_s", "real_1_s", "imag_rad_s"),
    "stability_summary.csv": ("value",),
    "recover.csv": ("direction_deg", "radius_ok_deg", "radius_fail_deg", "theta0_ok_deg", "theta_dot0_ok_deg_s"),
    "recover_summary.csv": ("lean_ok_pos_deg", "lean_fail_pos_deg", "lean_ok_neg_deg", "lean_fail_neg_deg",
                            "rate_ok_pos_deg_s", "rate_ok_neg_deg_s", "resolution_deg"),
}


NONEMPTY = {"summary.csv", "bounds.csv", "mc_summary.csv", "runs.csv", "sweep.csv", "tune.csv", "certificate.csv",
            "rare_events.csv", "rare_levels.csv", "eigenvalues.csv", "stability_summary.csv", "recover.csv",
            "recover_summary.csv"}


TABLES = {
    "deterministic": ("summary.csv", "bounds.csv", "warnings.csv"),
    "montecarlo": ("summary.csv", "bounds.csv", "warnings.csv", "mc_summary.csv", "sensitivity.csv", "runs.csv"),
    "sweep": ("sweep.csv", "recommended.csv"),
    "tune": ("tune.csv", "certificate.csv"),
    "stability": ("eigenvalues.csv", "stability_summary.csv"),
    "recover": ("recover.csv", "recover_summary.csv"),
}


NOTES = {"montecarlo": "mc_notes.txt", "sweep": "sweep_notes.txt", "tune": "tune_notes.txt",
         "recover": "recover_notes.txt"}


SKIP_TABLES = {"timeseries.csv"}  # large; its content is in the figures


KNOWN_TABLES = ({n for names in TABLES.values() for n in names} | {"sizing.csv", "rare_events.csv", "rare_levels.csv"}
                | SKIP_TABLES)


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
        data = readers.read_json_file(p)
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
    _check_manifest_fields(p, data)
    return data


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_manifest_fields(p: Path, m: dict) -> None:
    """The manifest entries the report computes with have the types escooter writes."""
    names = m.get("controllers")
    if names is not None:
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise _fail(p, f"controllers is {_short(names)}, not a list of controller names")
        twice = [n for n in dict.fromkeys(names) if names.count(n) > 1]
        if twice:
            raise _fail(p, f"controllers names {twice[0]!r} twice")
    for key, least in (("runs", 1), ("reservoir_runs", 0), ("workers", 1), ("sobol_base_runs", 1),
                       ("rare_event_runs", 0), ("directions", 4), ("rounds", 1)):
        v = m.get(key)
        if v is not None and (not _is_int(v) or v < least):
            raise _fail(p, f"{key} is {_short(v)}, not a whole number of at least {least}")
    seed = m.get("seed")
    if seed is not None and not _is_int(seed):
        raise _fail(p, f"seed is {_short(seed)}, not a whole number")
    for key in ("kind", "mode", "sweep_kind", "key", "plan", "command", "created_utc", "tool_version",
                "scenario_file", "scenario_sha256", "platform"):
        v = m.get(key)
        if v is not None and not isinstance(v, str):
            raise _fail(p, f"{key} is {_short(v)}, not a text")
    for key in ("wall_time_s", "simulation_wall_time_s", "weave_speed_m_s", "capsize_speed_m_s", "resolution_deg",
                "tolerance_deg"):
        v = m.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise _fail(p, f"{key} is {_short(v)}, not a number")
    for key in ("roll_limit_deg", "epsilon", "confidence", "settle_time_s", "tolerance"):
        v = m.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
            raise _fail(p, f"{key} is {_short(v)}, not a number")
    for key in ("verify_runs", "verify_seed"):
        v = m.get(key)
        if v is not None and (not _is_int(v) or v < (1 if key == "verify_runs" else 0)):
            raise _fail(p, f"{key} is {_short(v)}, not a whole number")
    designs = m.get("designs")
    if designs is not None and (not isinstance(designs, dict) or not all(_is_int(v) and v >= 1
                                                                         for v in designs.values())):
        raise _fail(p, f"designs is {_short(designs)}, not a count of designs per controller")
    speeds = m.get("speeds")
    if speeds is not None and (not isinstance(speeds, list) or not speeds or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in speeds)):
        raise _fail(p, f"speeds is {_short(speeds)}, not a list of speeds")
    versions = m.get("versions")
    if versions is not None and not isinstance(versions, dict):
        raise _fail(p, f"versions is {_short(versions)}, not a mapping of library versions")
    axes = m.get("axes")
    if axes is not None:
        if not isinstance(axes, dict) or not axes:
            raise _fail(p, f"axes is {_short(axes)}, not a mapping of grid values")
        for k, vals in axes.items():
            if (not isinstance(vals, list) or not vals or
                    not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                            for v in vals)):
                raise _fail(p, f"axes.{k} is {_short(vals)}, not a list of grid values")


def _short(v: Any) -> str:
    """A value as it appears in a message: its repr, cut to a readable length."""
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _study_kind(d: Path, m: dict) -> str:
    kind, mode = m.get("kind"), m.get("mode")
    if kind == "simulate" and mode in ("deterministic", "montecarlo"):
        return str(mode)
    if kind == "simulate" and mode is None:
        return "deterministic"
    if kind == "sweep":
        return "sweep"
    if kind == "tune":
        return "tune"
    if kind == "stability":
        return "stability"
    if kind == "recover":
        return "recover"
    raise _fail(d / MANIFEST, f"kind {kind!r}, mode {mode!r}: not a study this escooter can report "
                              f"(simulate, deterministic or Monte Carlo, sweep, tune, stability and recover)")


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
    if name == "warnings.csv" and "controller" in frame.columns:
        # a warning about the whole scenario (fall_angle: the fall angle below the initial roll) names no controller
        frame["controller"] = frame["controller"].fillna("")
    if "controller" in frame.columns:
        if frame["controller"].isna().any():
            i = int(frame["controller"].isna().to_numpy().nonzero()[0][0])
            raise _fail(p, f"corrupt: line {i + 2} has no controller")
        frame["controller"] = frame["controller"].astype(str)
    return frame


# channels per PNG colour type, and the bit depths each allows (PNG specification, section 11.2.2)
PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}


# Adam7 passes: (first column, first row, column step, row step)
ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))


MAX_IMAGE_BYTES = 256 * 2**20  # decoded size refused beyond this: a figure, not a decompression bomb


def _png_rows(width: int, height: int, bits_per_pixel: int, interlaced: bool) -> list[tuple[int, int]]:
    """(rows, bytes per row without the filter byte) of each (sub-)image of the scanline data."""
    if not interlaced:
        return [(height, (width * bits_per_pixel + 7) // 8)]
    out = []
    for x0, y0, dx, dy in ADAM7:
        w, h = (width - x0 + dx - 1) // dx, (height - y0 + dy - 1) // dy
        if w > 0 and h > 0:
            out.append((h, (w * bits_per_pixel + 7) // 8))
    return out


def decode_png(p: Path) -> tuple[bytes, int, int]:
    """Read a PNG file and check that it decodes; return (its bytes, width, height).

    Every chunk is checked against its CRC, the chunks must run from IHDR to IEND with
    nothing after it, and the image data is decompressed in full: it must hold exactly the
    scanlines the header announces, each with a valid filter type. A file cut short, with a
    damaged or random body, or of another format raises :class:`OutputError`, so that the
    report never embeds an image a browser would show as broken.
    """
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise _fail(p, f"cannot be read ({exc.strerror or exc})") from None
    if not data.startswith(PNG_MAGIC):
        raise _fail(p, "not a PNG image (corrupt figure)")
    pos, header, idat, plte, ended = len(PNG_MAGIC), None, [], False, False
    while not ended:
        if pos + 8 > len(data):
            raise _fail(p, "corrupt PNG image: the file was cut short (no end chunk)")
        length, ctype = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 12 + length
        if end > len(data):
            raise _fail(p, "corrupt PNG image: the file was cut short (a chunk is incomplete)")
        body = data[pos + 8:pos + 8 + length]
        name = ctype.decode("latin-1")
        if zlib.crc32(ctype + body) != struct.unpack(">I", data[end - 4:end])[0]:
            raise _fail(p, f"corrupt PNG image: checksum of chunk {name!r} does not match its content")
        if header is None and ctype != b"IHDR":
            raise _fail(p, "corrupt PNG image: it does not begin with its header chunk")
        if ctype == b"IHDR":
            if header is not None or length != 13:
                raise _fail(p, "corrupt PNG image: bad header chunk")
            header = struct.unpack(">IIBBBBB", body)
        elif ctype == b"PLTE":
            plte = True
        elif ctype == b"IDAT":
            idat.append(body)
        elif ctype == b"IEND":
            ended = True
        pos = end
    if pos != len(data):
        raise _fail(p, f"corrupt PNG image: {len(data) - pos} bytes after its end chunk")
    width, height, depth, colour, compression, filtering, interlace = header
    if (width == 0 or height == 0 or colour not in PNG_DEPTHS or depth not in PNG_DEPTHS[colour]
            or compression != 0 or filtering != 0 or interlace not in (0, 1) or (colour == 3 and not plte)):
        raise _fail(p, f"corrupt PNG image: header {width} x {height}, bit depth {depth}, colour type {colour}, "
                       f"interlace {interlace} is not a valid image")
    rows = _png_rows(width, height, depth * PNG_CHANNELS[colour], bool(interlace))
    expected = sum(h * (1 + n) for h, n in rows)
    if expected > MAX_IMAGE_BYTES:
        raise _fail(p, f"PNG image of {width} x {height} pixels is too large to embed")
    if not idat:
        raise _fail(p, "corrupt PNG image: no image data")
    z = zlib.decompressobj()
    try:
        raw = z.decompress(b"".join(idat), expected + 1)
    except zlib.error as exc:
        raise _fail(p, f"corrupt PNG image: the image data does not decompress ({exc})") from None
    if not z.eof or z.unused_data or len(raw) != expected:
        raise _fail(p, f"corrupt PNG image: the image data holds {len(raw)}{'+' if not z.eof else ''} bytes, "
                       f"the header announces {expected}")
    at = 0
    for h, n in rows:
        for _ in range(h):
            if raw[at] > 4:
                raise _fail(p, f"corrupt PNG image: scanline filter type {raw[at]} (0 to 4 exist)")
            at += 1 + n
    return data, int(width), int(height)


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
    st.scenario = _read_scenario(d)
    note = NOTES.get(kind)
    if note and (d / note).is_file():
        try:
            st.texts[note] = (d / note).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise _fail(d / note, f"unreadable ({exc})") from None
    if kind == "tune":
        st.texts[CHOSEN] = _read_chosen(d)
    names = listed if listed is not None else sorted(x.name for x in d.iterdir() if x.is_file())
    for name in names:
        if name.lower().endswith(".png"):
            st.images[name] = Image(d / name, *decode_png(d / name))
    _check_rows(st)
    return st


RESOLVED = "scenario.resolved.yaml"
CHOSEN = "chosen.yaml"


def _read_chosen(d: Path) -> str:
    """The chosen scenario of a tuning, as text, checked to be a valid scenario."""
    from ..scenario import scenario_from_dict

    p = d / CHOSEN
    if not p.is_file():
        raise _fail(p, "missing (every tuning output has it); the directory is incomplete")
    try:
        text = p.read_text(encoding="utf-8")
        data = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise _fail(p, f"unreadable ({first})") from None
    except RecursionError:
        raise _fail(p, "unreadable (nested too deeply)") from None
    if not isinstance(data, dict):
        raise _fail(p, "not a scenario (expected a mapping)")
    try:
        scenario_from_dict(data, base_dir=d)
    except ScenarioError as exc:
        raise _fail(p, f"not a valid scenario ({exc.lines()[0]})") from None
    return text


def _read_scenario(d: Path) -> dict:
    """The resolved scenario of a study, checked against the scenario models.

    Only a valid scenario is described; a resolved scenario holds its tables inline, so
    one that names a table file is refused rather than followed.
    """
    from ..scenario import scenario_from_dict

    p = d / RESOLVED
    if not p.is_file():
        raise _fail(p, "missing (every study output has it); the directory is incomplete")
    try:
        data = readers.read_yaml_file(p)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise _fail(p, f"unreadable ({first})") from None
    if not isinstance(data, dict):
        raise _fail(p, "not a scenario (expected a mapping)")
    stack = [("", data)]
    while stack:
        where, x = stack.pop()
        items = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else ()
        for k, v in items:
            if k == "file" and isinstance(x, dict):
                raise _fail(p, f"{where}file names a table file; a resolved scenario holds its tables inline")
            stack.append((f"{where}{k}.", v))
    try:
        scenario_from_dict(data, base_dir=d)
    except ScenarioError as exc:
        raise _fail(p, f"not a valid scenario ({exc.lines()[0]})") from None
    return data


def _key_text(columns: tuple[str, ...], key: tuple) -> str:
    if len(columns) == 1 and columns[0] in ("run", "point"):
        return f"{columns[0]} {_short(key[0])}"
    return " ".join(str(k) for k in key)


def _complete(st: Study, name: str, names: list[str], columns: tuple[str, ...],
              expected: Iterable[tuple] | dict[str, Iterable[tuple]], what: str, others: bool = False) -> None:
    """Every controller of the study has exactly one row of ``name`` for each key in
    ``expected`` (tuples of the ``columns``' values; a mapping gives them per controller).
    With ``others``, rows of further keys may exist (written by a newer engine).

    A table cut at a line boundary parses, but lacks the rows of its end: this finds them.
    """
    frame = st.tables.get(name)
    if frame is None:
        return
    p = st.path / name
    per = expected if isinstance(expected, dict) else dict.fromkeys(names, list(expected))
    foreign = [c for c in dict.fromkeys(frame["controller"]) if c not in names]
    if foreign:
        raise _fail(p, f"has rows of controller {foreign[0]!r}, which {MANIFEST} does not list")
    keys: dict[str, list[tuple]] = {n: [] for n in names}
    for r in zip(frame["controller"], *(frame[c] for c in columns)):
        keys[r[0]].append(tuple(r[1:]))
    for n in names:
        want = list(per.get(n, []))
        allowed = set(want)
        seen: set = set()
        for k in keys[n]:
            if k in seen:
                raise _fail(p, f"corrupt: the row of {n}{' ' + _key_text(columns, k) if k else ''} appears twice")
            seen.add(k)
            if not others and k not in allowed:
                raise _fail(p, f"corrupt: a row of {n} has {_key_text(columns, k)}, not one of the {what}")
        missing = [k for k in want if k not in seen]
        if not missing:
            continue
        if not columns:
            raise _fail(p, f"incomplete: no row of {n}, one of the {len(names)} controllers in {MANIFEST} "
                           f"(the table was cut short?)")
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise _fail(p, f"incomplete: {n} has {len(want) - len(missing)} of its {len(want)} rows ({what}); "
                       f"missing {_key_text(columns, missing[0])}{more} (the table was cut short?)")


def _check_rows(st: Study) -> None:
    """Cross-check the number of rows of each table with what the manifest says it holds."""
    from ..bounds import FAMILIES, QUANTITIES, SUPREMA

    m = st.manifest
    if st.kind in ("deterministic", "montecarlo"):
        names = m.get("controllers") or list(dict.fromkeys(st.tables["summary.csv"]["controller"]))
        _complete(st, "summary.csv", names, (), [()], "controllers")
        _complete(st, "bounds.csv", names, ("quantity", "family", "supremum"),
                  itertools.product(QUANTITIES, FAMILIES, SUPREMA),
                  f"{len(QUANTITIES)} quantities × {len(FAMILIES)} bound families × {len(SUPREMA)} suprema",
                  others=True)
    if st.kind == "montecarlo":
        runs = m.get("runs")
        if runs is not None:
            _complete(st, "runs.csv", names, ("run",), [(i,) for i in range(runs)],
                      f"runs 0 to {runs - 1} of the {runs} runs in {MANIFEST}")
        events = ["P(fallen)"] + [f"P({q}_{f}_{'post' if s == 'a_posteriori' else 'prior'}_violated)"
                                  for q in QUANTITIES for f in FAMILIES for s in SUPREMA]
        _complete(st, "mc_summary.csv", names, ("metric",),
                  [(x,) for x in ("theta_max_rad", "theta_dot_max_rad_s", "tau_peak_Nm", "tau_rms_Nm", *events)],
                  "peaks and event probabilities every Monte Carlo summary has", others=True)
        # sensitivity: each output against every input sampled for the controller (runs.csv);
        # a Saltelli design adds max |theta_dot| and the fall indicator (escooter_cli.sobol)
        r = st.tables["runs.csv"]
        sens = st.tables["sensitivity.csv"]
        outputs = ("theta_max_rad", "tau_peak_Nm")
        if m.get("sobol_base_runs") is not None:
            from ..sobol import COLUMNS as SOBOL_COLUMNS, OUTPUTS as SOBOL_OUTPUTS

            outputs = tuple(SOBOL_OUTPUTS)
            _need_columns(st, "sensitivity.csv", tuple(SOBOL_COLUMNS), "the Sobol indices of a Saltelli design")
            _check_saltelli(st, names)
        sampled = [c for c in r.columns if c.startswith(("scooter.", "initial.", "controllers.", "inputs."))]
        grid = {}
        for n in names:
            g = r[r["controller"] == n]
            own = [c for c in sampled if g[c].notna().any() and (
                not c.startswith("controllers.") or c.startswith((f"controllers.{n}.", "controllers.*.")))]
            inputs = list(dict.fromkeys(own + list(sens.loc[sens["controller"] == n, "input"])))
            grid[n] = list(itertools.product(outputs, inputs))
        _complete(st, "sensitivity.csv", names, ("output", "input"), grid,
                  f"{len(outputs)} outputs ({', '.join(outputs)}) × the inputs sampled for the controller")
        _check_rare_events(st, names)
    if st.kind == "stability":
        _check_stability(st)
    if st.kind == "recover":
        names = m.get("controllers") or list(dict.fromkeys(st.tables["recover_summary.csv"]["controller"]))
        _complete(st, "recover_summary.csv", names, (), [()], "controllers")
        n_dir = m.get("directions")
        if n_dir:
            _complete(st, "recover.csv", names, ("direction_deg",),
                      # as escooter_cli.recover writes them (to 9 decimals) and the CSV keeps them (10 digits)
                      [(float(f"{round(i * (2.0 * math.pi / n_dir) / (math.pi / 180.0), 9):.10g}"),)
                       for i in range(n_dir)],
                      f"{n_dir} rays 0 to {360.0 * (n_dir - 1) / n_dir:g} deg of the {n_dir} directions in {MANIFEST}")
    if st.kind == "sweep":
        names = m.get("controllers") or list(dict.fromkeys(st.tables["sweep.csv"]["controller"]))
        axes = m.get("axes")
        if axes:
            n_pts = math.prod(len(v) for v in axes.values())
            _complete(st, "sweep.csv", names, ("point",), [(i,) for i in range(n_pts)],
                      f"grid points 0 to {n_pts - 1} of the {' × '.join(str(len(v)) for v in axes.values())} "
                      f"grid in {MANIFEST}")
        _complete(st, "recommended.csv", names, (), [()], "controllers")
        _complete(st, "sizing.csv", names, (), [()], "controllers")
    if st.kind == "tune":
        names = m.get("controllers") or list(dict.fromkeys(st.tables["certificate.csv"]["controller"]))
        _complete(st, "certificate.csv", names, (), [()], "controllers")
        designs = m.get("designs")
        if isinstance(designs, dict):
            per = {n: [(i,) for i in range(int(designs.get(n, 0)))] for n in names}
            _complete(st, "tune.csv", names, ("design",), per, f"designs each controller evaluated ({MANIFEST})")


def _need_columns(st: Study, name: str, columns: tuple[str, ...], why: str) -> None:
    missing = [c for c in columns if c not in st.tables[name].columns]
    if missing:
        raise _fail(st.path / name, f"corrupt or not written by escooter: missing column(s) {', '.join(missing)} "
                                    f"({why}, which {MANIFEST} records)")


def _validated_scenario(st: Study):
    from ..scenario import scenario_from_dict

    return scenario_from_dict(st.scenario, base_dir=st.path)


def _check_saltelli(st: Study, names: list[str]) -> None:
    """A Saltelli design has N (d + 2) runs per controller: each of the N base samples once in
    A, in B and in AB_i for each of the d sampled inputs (``escooter_cli.study.design_runs``)."""
    from ..uncertainty import dimensions

    m = st.manifest
    _need_columns(st, "runs.csv", ("sobol_matrix", "sobol_input", "base_sample"), "a Saltelli design")
    base = m["sobol_base_runs"]
    d = len(dimensions(_validated_scenario(st))[0])
    if m.get("runs") is not None and m["runs"] != base * (d + 2):
        raise _fail(st.path / MANIFEST, f"runs is {m['runs']}, but a Saltelli design of {base} base samples and "
                                        f"{d} sampled inputs has {base} × ({d} + 2) = {base * (d + 2)} runs")
    matrices = ["A", "B"] + [f"AB_{i + 1}" for i in range(d)]
    _complete(st, "runs.csv", names, ("sobol_matrix", "base_sample"), itertools.product(matrices, range(base)),
              f"base samples 0 to {base - 1} in each of the {d + 2} matrices A, B, AB_1 to AB_{d}")


def _check_rare_events(st: Study, names: list[str]) -> None:
    """rare_events.csv: one row per controller and event of uncertainty.rare_events;
    rare_levels.csv: levels 0 to levels - 1 of each; their runs add up to rare_event_runs."""
    sc = _validated_scenario(st)
    rare = sc.uncertainty.rare_events if sc.uncertainty is not None else None
    have = [n for n in ("rare_events.csv", "rare_levels.csv") if n in st.tables]
    if rare is None:
        if have:
            raise _fail(st.path / have[0], "the scenario has no uncertainty.rare_events section; this table does "
                                           "not belong to this study")
        return
    for n in ("rare_events.csv", "rare_levels.csv"):
        if n not in st.tables:
            raise _fail(st.path / n, "missing (the scenario asks for rare events: uncertainty.rare_events); the "
                                     "directory is incomplete")
    labels = [e.label for e in rare.events]
    ctrls = rare.controllers or names
    _complete(st, "rare_events.csv", names, ("event",), {n: [(x,) for x in labels] for n in ctrls},
              f"{len(labels)} event(s) of uncertainty.rare_events for each of its controllers")
    ev = st.tables["rare_events.csv"]
    p = st.path / "rare_events.csv"
    levels: dict[str, list[tuple]] = {n: [] for n in names}
    for i, r in enumerate(ev.itertuples(index=False)):
        n_levels, runs = r.levels, r.runs
        for what, v in (("levels", n_levels), ("runs", runs)):
            if not (math.isfinite(float(v)) and float(v) == int(v) and v >= 1):  # numeric: checked when read
                raise _fail(p, f"corrupt: {what} of {r.controller} {r.event!r} (line {i + 2}) is {_short(v)}, not "
                               f"a whole number of at least 1")
        levels[r.controller] += [(r.event, k) for k in range(int(n_levels))]
    _complete(st, "rare_levels.csv", names, ("event", "level"), levels,
              "levels 0 to levels − 1 of each event (the levels column of rare_events.csv)")
    total = st.manifest.get("rare_event_runs")
    if total is not None and int(ev["runs"].sum()) != total:
        raise _fail(p, f"incomplete or corrupt: its runs add up to {int(ev['runs'].sum())}, {MANIFEST} records "
                       f"rare_event_runs {total}")


#: eigenvalues of the free-steer Whipple model at each speed (roll and steer angles and rates)
EIGENVALUES_PER_SPEED = 4


def _check_stability(st: Study) -> None:
    """eigenvalues.csv: four rows at each speed of the manifest, no other speed;
    stability_summary.csv: the weave and capsize speeds, as the manifest records them."""
    import numpy as np

    m = st.manifest
    e = st.tables["eigenvalues.csv"]
    p = st.path / "eigenvalues.csv"
    got = e["speed_m_s"].to_numpy(float)
    if np.isnan(got).any():
        raise _fail(p, f"corrupt: line {int(np.isnan(got).nonzero()[0][0]) + 2} has no speed")
    speeds = np.asarray(m["speeds"] if m.get("speeds") else sorted(set(got)), float)
    order = np.argsort(speeds)
    at = np.clip(np.searchsorted(speeds[order], got), 0, len(speeds) - 1)
    below = np.clip(at - 1, 0, len(speeds) - 1)
    near = np.where(np.abs(speeds[order][below] - got) < np.abs(speeds[order][at] - got), below, at)
    idx = order[near]
    off = ~np.isclose(got, speeds[idx], rtol=1e-8, atol=1e-12)
    if off.any():
        i = int(off.nonzero()[0][0])
        raise _fail(p, f"corrupt: line {i + 2} is at {got[i]:g} m/s, not one of the {len(speeds)} speeds in "
                       f"{MANIFEST}")
    counts = np.bincount(idx, minlength=len(speeds))
    bad = (counts != EIGENVALUES_PER_SPEED).nonzero()[0]
    if bad.size:
        k = int(bad[0])
        raise _fail(p, f"incomplete: {counts[k]} of the {EIGENVALUES_PER_SPEED} eigenvalues at {speeds[k]:g} m/s"
                       f"{f' and {bad.size - 1} more speeds' if bad.size > 1 else ''} (the table was cut short?)")
    summ = st.tables["stability_summary.csv"]
    p = st.path / "stability_summary.csv"
    for q in ("weave_speed_m_s", "capsize_speed_m_s"):
        rows = summ[summ["quantity"].astype(str) == q]
        if len(rows) != 1:
            raise _fail(p, f"{'incomplete: no row' if rows.empty else 'corrupt: more than one row'} of {q} (the "
                           f"weave and capsize speeds each have one)")
        v, want = float(rows["value"].iloc[0]), m.get(q)
        if want is not None and not (math.isnan(v) and math.isnan(want) or math.isclose(v, want, rel_tol=1e-8)):
            raise _fail(p, f"corrupt: {q} is {v:g}, {MANIFEST} records {want:g}")
