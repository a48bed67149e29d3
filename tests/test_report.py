"""escooter report: one self-contained HTML file and a Markdown twin of study outputs.

Small studies (a 4 s paper run, a 16-run Monte Carlo, a 2 x 2 gain sweep) are written once
per module; every test reads them. The browser test renders a report in headless
Chromium and is skipped where Chromium is not installed.
"""

from __future__ import annotations

import base64
import hashlib
import html
import io
import json
import re
import shutil
import struct
import subprocess
import tempfile
import zlib
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from escooter_cli.cli import app
from escooter_cli.errors import OutputError
from escooter_cli.outputs import FORMAT_VERSION
from escooter_cli.report import build_report
from escooter_cli.report.formatting import fnum

from .conftest import study_dict, write_yaml

CHROMIUM = Path(shutil.which("chromium") or shutil.which("chromium-browser") or "/usr/bin/chromium")


def _run(*args) -> None:
    res = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="module")
def studies(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("report_studies")
    paper = study_dict("paper")
    paper["duration"] = 4.0
    paper_yaml = write_yaml(base / "paper_short.yaml", paper)
    mc = study_dict("paper_montecarlo")
    mc["duration"] = 3.0
    mc["uncertainty"]["runs"] = 16
    mc["uncertainty"]["reservoir"] = 4
    mc["uncertainty"]["replicates"] = 4
    mc_yaml = write_yaml(base / "mc_short.yaml", mc)
    out = {"det": base / "det", "mc": base / "mc", "sw": base / "sw"}
    _run("simulate", paper_yaml, "--out", out["det"])
    _run("simulate", mc_yaml, "--out", out["mc"], "--workers", "1")
    _run("sweep", "gains", paper_yaml, "--kp", "250,350", "--kd", "60,90", "--out", out["sw"], "--workers", "1",
         "--controller", "PD", "--controller", "PDFLU")
    return out


@pytest.fixture(scope="module")
def full_report(studies, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report_out") / "report.html"
    written = build_report([studies["det"], studies["mc"], studies["sw"]], out)
    assert written[0] == out
    return out


# ----------------------------------------------------------------------------- helpers


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict]] = []
        self.script_bodies: list[str] = []
        self.style_bodies: list[str] = []
        self._in: str | None = None

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, {k: (v or "") for k, v in attrs}))
        if tag in ("script", "style"):
            self._in = tag

    def handle_startendtag(self, tag, attrs):
        self.tags.append((tag, {k: (v or "") for k, v in attrs}))

    def handle_endtag(self, tag):
        if tag == self._in:
            self._in = None

    def handle_data(self, data):
        if self._in == "script":
            self.script_bodies.append(data)
        elif self._in == "style":
            self.style_bodies.append(data)


REMOTE = re.compile(r"^\s*(https?:)?//", re.I)


def self_containment_problems(text: str) -> list[str]:
    """Why an HTML document would need anything but itself (empty list: self-contained)."""
    p = _Tags()
    p.feed(text)
    problems = []
    for tag, attrs in p.tags:
        for name in ("src", "href", "srcset", "poster", "data", "action", "background"):
            v = attrs.get(name)
            if v is not None and (REMOTE.match(v) or re.search(r"https?://", v, re.I)):
                problems.append(f"<{tag} {name}={v[:60]!r}> points elsewhere")
        if tag == "img" and not attrs.get("src", "").startswith("data:image/"):
            problems.append(f"<img src={attrs.get('src', '')[:60]!r}> is not a data: URI")
        if tag == "script" and "src" in attrs:
            problems.append(f"<script src={attrs['src']!r}> loads an external script")
        if tag == "link" and "stylesheet" in attrs.get("rel", "").lower() and attrs.get("href"):
            problems.append(f"<link rel=stylesheet href={attrs['href']!r}> loads an external stylesheet")
        if tag == "link" and attrs.get("href") and not attrs["href"].startswith("#"):
            problems.append(f"<link href={attrs['href']!r}> refers to another resource")
        if "style" in attrs and re.search(r"url\(\s*['\"]?\s*(https?:)?//", attrs["style"], re.I):
            problems.append(f"<{tag} style=...> uses a remote url()")
    for css in p.style_bodies:
        for m in re.finditer(r"url\(\s*['\"]?([^'\")]*)", css, re.I):
            if not m.group(1).startswith("data:"):
                problems.append(f"CSS url({m.group(1)[:60]}) is not a data: URI")
        if "@import" in css:
            problems.append("CSS @import")
    return problems


def md_image_links(md: Path) -> list[str]:
    return re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", md.read_text(encoding="utf-8"))


def leftovers(where: Path) -> list[str]:
    return sorted(p.name for p in where.iterdir())


# ----------------------------------------------------------------------------- building


@pytest.mark.slow
def test_report_of_the_three_kinds_builds_through_the_cli(studies, tmp_path, cli):
    out = tmp_path / "all.html"
    res = cli("report", studies["det"], studies["mc"], studies["sw"], "--out", out)
    assert res.exit_code == 0, res.output
    assert "wrote" in res.stdout and "all.html" in res.stdout
    assert out.is_file() and (tmp_path / "all.md").is_file() and (tmp_path / "all_files").is_dir()
    assert leftovers(tmp_path) == ["all.html", "all.md", "all_files"]  # no temporary files left
    text = out.read_text(encoding="utf-8")
    # one section per directory, in order, and a table of contents pointing at them
    for i in (1, 2, 3):
        assert f'id="s{i}"' in text and f'href="#s{i}"' in text
    assert text.index('id="s1"') < text.index('id="s2"') < text.index('id="s3"')
    assert "deterministic simulation" in text and "Monte Carlo study" in text and "gain sweep" in text


@pytest.mark.slow
def test_deterministic_section_has_scenario_parameters_figures_bounds_and_warnings(studies, full_report):
    text = full_report.read_text(encoding="utf-8")
    sec = text[text.index('id="s1"'):text.index('id="s2"')]
    # the scenario in words and the paper's Table I side by side
    assert "lemniscate of Bernoulli of half-width a = 15 m" in sec
    assert "sinusoidal speed" in sec and "Simulated for 4 s" in sec and "time step of 0.001 s" in sec
    assert "Parameters (cf. the paper&#x27;s Table I)" in sec or "Parameters (cf. the paper's Table I)" in sec
    for label in ("mass m", "COM height h", "COM distance r", "roll inertia I_θ", "wheelbase w_b",
                  "measured speed scale", "speed bias", "K_p", "K_d"):
        assert label in sec, label
    assert "11.2 (−20 %)" in sec  # PDU's mass estimate, with its error
    # figures with captions
    for name in ("inputs", "roll angle", "roll rate", "torque"):
        assert f'alt="{name}"' in sec, name
    assert sec.count("<figcaption>") == 4
    # bounds table: per family a verdict, bound, margin (angles in degrees, with units)
    assert "Theoretical bounds" in sec and "margin" in sec and " deg" in sec and "deg/s" in sec
    assert re.search(r'<b class="ok">held</b>', sec)
    assert "Bounds with the a priori supremum" in sec
    assert "No warnings" in sec
    # provenance straight from the manifest
    m = json.loads((studies["det"] / "manifest.json").read_text())
    assert m["scenario_sha256"] in sec and m["tool_version"] in sec
    assert m["versions"]["numpy"] in sec and m["versions"]["python"] in sec
    # the command as it was given (in-process here: not the test runner's own command line)
    assert m["command"].split()[:3] == ["escooter", "simulate", str(studies["det"].parent / "paper_short.yaml")]
    assert html.escape(m["command"], quote=False) in sec or html.escape(m["command"]) in sec


@pytest.mark.slow
def test_monte_carlo_section_has_probabilities_quantiles_figures_and_sensitivity(studies, full_report):
    text = full_report.read_text(encoding="utf-8")
    sec = text[text.index('id="s2"'):text.index('id="s3"')]
    assert "Monte Carlo statistics" in sec and "Wilson" in sec
    assert "falls" in sec and "exceeds the paper bound (a posteriori)" in sec
    assert re.search(r"0 of 16 · 0 % \[0 %, \d", sec)  # counts, probability and interval
    assert "95 %" in sec and "median" in sec and "max |θ| after the settle time" in sec
    for alt in ("roll angle envelope", "ECDF of max roll", "measured against bound", "convergence", "sensitivity"):
        assert f'alt="{alt}"' in sec, alt
    assert "Sensitivity" in sec and "Spearman ρ" in sec and "scooter.mass [kg]" in sec
    assert "Uncertain quantities" in sec and "uniform on [14, 24] kg" in sec
    m = json.loads((studies["mc"] / "manifest.json").read_text())
    assert f"seed {m['seed']}" in sec and m["scenario_sha256"] in sec
    assert "Worst runs" in sec


@pytest.mark.slow
def test_sweep_section_has_maps_pareto_and_recommendation(studies, full_report):
    text = full_report.read_text(encoding="utf-8")
    sec = text[text.index('id="s3"'):]
    assert "K_p ∈ {250, 350} N m/rad" in sec and "K_d ∈ {60, 90} N m s/rad" in sec
    assert "Recommendation per controller" in sec and "recommended" in sec
    assert "Grid points by outcome" in sec and "Non-dominated grid points" in sec
    for n in ("PD", "PDFLU"):
        assert f'alt="sweep map {n}"' in sec
    assert 'alt="sweep map PDU"' not in sec  # only the swept controllers
    assert 'alt="Pareto plot"' in sec


def test_numbers_are_rounded_for_people():
    assert fnum(0.08975155262) == "0.08975"
    assert fnum(5.14238517) == "5.142"
    assert fnum(300.0) == "300"
    assert fnum(-3.496067778, 3) == "−3.5"
    assert fnum(1.065814104e-14) == "1.066 × 10⁻¹⁴"
    assert fnum(float("nan")) == "—" and fnum(None) == "—"


# ----------------------------------------------------------------------------- self-contained


@pytest.mark.slow
def test_html_is_self_contained(full_report):
    text = full_report.read_text(encoding="utf-8")
    assert self_containment_problems(text) == []
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert not re.search(r"url\(\s*['\"]?\s*https?:", text, re.I)
    p = _Tags()
    p.feed(text)
    imgs = [a for t, a in p.tags if t == "img"]
    assert len(imgs) >= 15 and all(a["src"].startswith("data:image/png;base64,") for a in imgs)
    scripts = [a for t, a in p.tags if t == "script"]
    assert len(scripts) == 1 and "src" not in scripts[0]  # one inline script: the image counter
    assert not [a for t, a in p.tags if t == "link"]
    # a Content-Security-Policy forbids any fetch but data: images even if something slipped in
    assert "default-src 'none'" in text and "img-src data:" in text


def test_the_self_containment_check_catches_external_resources():
    bad = ('<html><head><link rel="stylesheet" href="https://cdn.example/x.css">'
           '<script src="https://cdn.example/x.js"></script><style>body{background:url(http://x/y.png)}</style>'
           '</head><body><img src="figure.png"><a href="http://example.org">x</a></body></html>')
    problems = self_containment_problems(bad)
    assert len(problems) >= 5
    assert self_containment_problems('<img src="data:image/png;base64,AAAA"><a href="#s1">x</a>') == []


@pytest.mark.slow
def test_markdown_twin_has_the_text_and_relative_image_links(full_report):
    md = full_report.with_suffix(".md")
    text = md.read_text(encoding="utf-8")
    links = md_image_links(md)
    html_imgs = full_report.read_text(encoding="utf-8").count("<img ")
    assert len(links) == html_imgs
    for link in links:
        assert not re.match(r"^[a-z]+:", link) and not link.startswith("/"), link  # relative
        target = md.parent / unquote(link)
        assert target.is_file(), link
        assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert target.parent == md.parent / "report_files"
    for heading in ("## 1. ", "## 2. ", "## 3. ", "### Theoretical bounds", "### Monte Carlo statistics",
                    "### Sweep", "### Provenance"):
        assert heading in text, heading
    assert "| controller |" in text and "\\|θ\\|" in text  # tables, pipes in cells escaped
    assert "http://" not in text and "https://" not in text


# ----------------------------------------------------------------------------- refusals


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _bad_inputs(studies, tmp: Path):
    """(name, directory, expected words in the message)."""
    cases = []
    empty = tmp / "empty"
    empty.mkdir()
    cases.append(("empty directory", empty, ["not an escooter study output", "manifest.json"]))
    cases.append(("missing directory", tmp / "nowhere", ["no such directory"]))
    other = tmp / "other"
    other.mkdir()
    (other / "manifest.json").write_text(json.dumps({"tool": "something-else", "format_version": 1}))
    cases.append(("another tool's manifest", other, ["not written by escooter"]))
    broken = _copy(studies["det"], tmp / "broken_manifest")
    (broken / "manifest.json").write_text('{"tool": "escooter", "format_version": 1,')
    cases.append(("corrupt manifest", broken, ["manifest.json", "not valid JSON"]))
    newer = _copy(studies["det"], tmp / "newer")
    m = json.loads((newer / "manifest.json").read_text())
    m["format_version"] = FORMAT_VERSION + 1
    (newer / "manifest.json").write_text(json.dumps(m))
    cases.append(("newer format", newer, [f"format_version {FORMAT_VERSION + 1}", "newer than this escooter"]))
    missing = _copy(studies["det"], tmp / "missing_csv")
    (missing / "bounds.csv").unlink()
    cases.append(("missing CSV", missing, ["bounds.csv", "missing"]))
    corrupt = _copy(studies["mc"], tmp / "corrupt_csv")
    (corrupt / "mc_summary.csv").write_bytes(b"\x00\xff\xfe garbage\n\x01,\x02\n")
    cases.append(("corrupt CSV", corrupt, ["mc_summary.csv", "corrupt"]))
    truncated = _copy(studies["sw"], tmp / "truncated_csv")
    (truncated / "sweep.csv").write_text("point,controller\n0,PD\n")
    cases.append(("CSV without its columns", truncated, ["sweep.csv", "missing column"]))
    cut = _copy(studies["det"], tmp / "cut_short_csv")
    data = (cut / "bounds.csv").read_bytes()
    (cut / "bounds.csv").write_bytes(data[: len(data) // 2])
    cases.append(("CSV cut short", cut, ["bounds.csv", "cut short"]))
    text_in_numbers = _copy(studies["det"], tmp / "text_in_numbers")
    lines = (text_in_numbers / "summary.csv").read_text().splitlines()
    head = lines[0].split(",")
    row = lines[1].split(",")
    row[head.index("theta_max_rad")] = "abc"
    (text_in_numbers / "summary.csv").write_text("\n".join([lines[0], ",".join(row)] + lines[2:]) + "\n")
    cases.append(("text in a numeric column", text_in_numbers, ["summary.csv", "theta_max_rad", "not a number"]))
    empty_csv = _copy(studies["det"], tmp / "empty_csv")
    (empty_csv / "summary.csv").write_text("")
    cases.append(("empty CSV", empty_csv, ["summary.csv", "empty"]))
    png = _copy(studies["det"], tmp / "corrupt_png")
    (png / "roll.png").write_bytes(b"not a png at all")
    cases.append(("corrupt figure", png, ["roll.png", "not a PNG"]))
    return cases


@pytest.mark.slow
def test_bad_inputs_exit_2_with_a_clear_message_and_leave_no_file(studies, tmp_path, cli):
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    outdir = tmp_path / "out"
    outdir.mkdir()
    for name, d, words in _bad_inputs(studies, inputs):
        out = outdir / "r.html"
        # a good directory first: nothing of it may be written either
        res = cli("report", studies["det"], d, "--out", out)
        assert res.exit_code == 2, (name, res.output)
        err = res.stderr.strip()
        assert err.startswith("error: ") and len(err.splitlines()) == 1, (name, err)
        assert str(d.name) in err, (name, err)  # names the directory (or its file)
        for w in words:
            assert w in err, (name, w, err)
        assert "Traceback" not in res.output
        assert leftovers(outdir) == [], (name, leftovers(outdir))


@pytest.mark.slow
def test_build_report_raises_output_error(studies, tmp_path):
    with pytest.raises(OutputError, match="not an escooter study output"):
        build_report([tmp_path], tmp_path / "x.html")
    with pytest.raises(OutputError, match="at least one"):
        build_report([], tmp_path / "x.html")
    with pytest.raises(OutputError, match="ending in .html"):
        build_report([studies["det"]], tmp_path / "x.pdf")
    with pytest.raises(OutputError, match="inside the study output"):
        build_report([studies["det"]], studies["det"] / "x.html")
    assert not (studies["det"] / "x.html").exists()
    assert not (tmp_path / "x.html").exists()


@pytest.mark.slow
def test_existing_report_is_refused_without_force_and_replaced_with_it(studies, tmp_path, cli):
    out = tmp_path / "r.html"
    assert cli("report", studies["det"], "--out", out).exit_code == 0
    first = out.read_text(encoding="utf-8")
    (tmp_path / "r_files" / "stale.png").write_bytes(b"\x89PNG\r\n\x1a\nstale")
    res = cli("report", studies["sw"], "--out", out)
    assert res.exit_code == 2 and "add --force" in res.stderr and "r.html" in res.stderr
    assert out.read_text(encoding="utf-8") == first
    # a failing --force run keeps the previous report whole
    res = cli("report", tmp_path / "nowhere", "--out", out, "--force")
    assert res.exit_code == 2 and out.read_text(encoding="utf-8") == first
    assert (tmp_path / "r_files" / "stale.png").exists()
    res = cli("report", studies["sw"], "--out", out, "--force")
    assert res.exit_code == 0, res.output
    assert "gain sweep" in out.read_text(encoding="utf-8")
    assert not (tmp_path / "r_files" / "stale.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.html", "r.md", "r_files"]
    links = md_image_links(tmp_path / "r.md")
    assert links and all((tmp_path / unquote(x)).is_file() for x in links)


@pytest.mark.slow
def test_a_failed_write_leaves_the_previous_report_whole(studies, tmp_path, monkeypatch):
    import escooter_cli.report.writing as writing

    out = tmp_path / "r.html"
    build_report([studies["det"]], out)
    before = {p.name: p.read_bytes() for p in (out, tmp_path / "r.md")}
    figures = sorted(p.name for p in (tmp_path / "r_files").iterdir())
    real = writing.os.replace

    def failing(src, dst):
        if Path(dst) == out and ".tmp-" in Path(src).name:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(writing.os, "replace", failing)
    with pytest.raises(OutputError, match="No space left on device"):
        build_report([studies["sw"]], out, force=True)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in (out, tmp_path / "r.md")} == before
    assert sorted(p.name for p in (tmp_path / "r_files").iterdir()) == figures
    assert leftovers(tmp_path) == ["r.html", "r.md", "r_files"]


@pytest.mark.slow
def test_a_figure_folder_holding_other_files_is_never_replaced(studies, tmp_path, cli):
    out = tmp_path / "r.html"
    (tmp_path / "r_files").mkdir()
    (tmp_path / "r_files" / "notes.txt").write_text("mine")
    res = cli("report", studies["det"], "--out", out, "--force")
    assert res.exit_code == 2 and "refusing to replace" in res.stderr
    assert (tmp_path / "r_files" / "notes.txt").read_text() == "mine" and not out.exists()


@pytest.mark.slow
def test_extra_columns_and_files_from_newer_engines_are_tolerated(studies, tmp_path):
    d = _copy(studies["det"], tmp_path / "det_plus")
    s = (d / "summary.csv").read_text().splitlines()
    s = [s[0] + ",wheel_speed_max_rpm"] + [line + ",1234.5" for line in s[1:]]
    (d / "summary.csv").write_text("\n".join(s) + "\n")
    shutil.copy(d / "roll.png", d / "future_figure.png")
    m = json.loads((d / "manifest.json").read_text())
    m["files"] = sorted(m["files"] + ["future_figure.png"])
    m["actuator"] = {"type": "momentum_wheel"}
    (d / "manifest.json").write_text(json.dumps(m))
    out = tmp_path / "r.html"
    build_report([d], out)
    text = out.read_text(encoding="utf-8")
    assert "Other figures" in text and "future_figure.png" in text and "momentum_wheel" in text


# ----------------------------------------------------------------------------- in a browser


def _chromium(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    profile = tempfile.mkdtemp(prefix="escooter-chromium-")
    try:
        return subprocess.run(
            [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--disable-extensions", "--hide-scrollbars", f"--user-data-dir={profile}", *args],
            capture_output=True, text=True, timeout=timeout)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="chromium not installed (the CI installs Debian's chromium)")
def test_report_renders_in_headless_chromium_with_all_its_images(studies, tmp_path):
    import matplotlib.image as mpimg
    import numpy as np

    out = tmp_path / "report.html"
    build_report([studies["det"]], out)
    n_img = out.read_text(encoding="utf-8").count("<img ")
    url = out.resolve().as_uri()
    shot = tmp_path / "shot.png"
    res = _chromium("--window-size=1280,3000", "--virtual-time-budget=5000", f"--screenshot={shot}", url)
    assert shot.is_file() and shot.stat().st_size > 20_000, res.stderr[-2000:]
    img = mpimg.imread(shot)
    assert img.shape[0] == 3000 and img.shape[1] == 1280
    gray = img[..., :3].mean(axis=2)
    assert gray.std() > 0.05  # not a blank page
    assert (gray < 0.5).mean() > 0.01  # text and figures drawn in dark ink somewhere
    rgb = (img[::4, ::4, :3] * 255).astype(np.uint32)
    assert np.unique(rgb[..., 0] << 16 | rgb[..., 1] << 8 | rgb[..., 2]).size > 50  # many colours: figures

    res = _chromium("--virtual-time-budget=5000", "--run-all-compositor-stages-before-draw", "--dump-dom", url)
    body = re.search(r"<body([^>]*)>", res.stdout)
    assert body, res.stderr[-2000:]
    attrs = dict(re.findall(r'(data-[a-z-]+)="([^"]*)"', body.group(1)))
    assert attrs.get("data-report-ready") == "1", attrs
    assert int(attrs["data-images"]) == n_img > 0
    assert int(attrs["data-images-loaded"]) == n_img  # every embedded figure decoded


# ----------------------------------------------------------------------------- broken inputs


def _chunk(ctype: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + ctype + body + struct.pack(">I", zlib.crc32(ctype + body))


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png(width: int, height: int, raw: bytes, *, colour: int = 0, interlace: int = 0,
         idat: bytes | None = None) -> bytes:
    """A PNG of 8-bit samples from its scanline data (filter bytes included), built by hand."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, colour, 0, 0, interlace)
    return (PNG_MAGIC + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw) if idat is None else idat)
            + _chunk(b"IEND", b""))


def _damaged_pngs(good: bytes) -> dict[str, bytes]:
    """Ways a figure file breaks: each must be refused before it is embedded."""
    rng = np.random.default_rng(7)
    n_idat = good.index(b"IDAT")
    flipped = bytearray(good)
    flipped[n_idat + 100] ^= 0x01
    rows = 2 * (1 + 3)  # a 3 x 2 grey image
    return {
        "cut to 200 bytes": good[:200],
        "random body": good[:8] + rng.integers(0, 256, len(good) - 8, dtype=np.uint8).tobytes(),
        "random body after a valid header": good[:33] + rng.integers(0, 256, len(good) - 33, dtype=np.uint8).tobytes(),
        "one bit flipped in the image data": bytes(flipped),
        "no end chunk": good[:-12],
        "bytes after the end chunk": good + b"\x00" * 16,
        "random image data with valid checksums": _png(3, 2, b"", idat=rng.integers(0, 256, 64, dtype=np.uint8)
                                                        .tobytes()),
        "image data shorter than the header says": _png(3, 2, b"\x00" * (rows - 1)),
        "image data longer than the header says": _png(3, 2, b"\x00" * (rows + 4)),
        "an unknown scanline filter": _png(3, 2, b"\x07" + b"\x00" * (rows - 1)),
        "zero width": _png(0, 2, b"\x00\x00"),
    }


@pytest.mark.slow
def test_damaged_figures_are_refused_before_they_are_embedded(studies, tmp_path):
    good = (studies["det"] / "roll.png").read_bytes()
    for name, data in _damaged_pngs(good).items():
        d = _copy(studies["det"], tmp_path / name.replace(" ", "_"))
        (d / "roll.png").write_bytes(data)
        with pytest.raises(OutputError, match=r"roll\.png: (corrupt PNG image|not a PNG)") as exc:
            build_report([d], tmp_path / "r.html")
        assert len(str(exc.value).splitlines()) == 1, name
        assert not (tmp_path / "r.html").exists(), name


def test_the_figure_check_accepts_every_png_layout_a_decoder_reads(tmp_path):
    """Pillow (matplotlib's image reader) is the reference: every kind of PNG it writes, and an
    interlaced one built by hand, is accepted with the size Pillow reads."""
    import matplotlib.image as mpimg
    from PIL import Image

    from escooter_cli.report.loading import decode_png

    rng = np.random.default_rng(3)
    pixels = rng.integers(0, 256, (13, 21, 4), dtype=np.uint8)
    cases = {}
    rgba = Image.fromarray(pixels)
    for mode in ("1", "L", "LA", "P", "RGB", "RGBA", "I;16"):
        img = Image.fromarray(pixels[..., 0].astype(np.uint16) * 257) if mode == "I;16" else rgba.convert(mode)
        assert img.mode == mode
        p = tmp_path / f"{mode.replace(';', '')}.png"
        img.save(p)
        cases[mode] = p
    # Adam7: a 5 x 3 grey image of distinct values; its seven passes hold these pixels
    grey = np.arange(15, dtype=np.uint8).reshape(3, 5) * 10
    raw = b""
    for x0, y0, dx, dy in ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
                           (0, 1, 1, 2)):
        sub = grey[y0::dy, x0::dx]
        if sub.size:
            raw += b"".join(b"\x00" + r.tobytes() for r in sub)
    p = tmp_path / "interlaced.png"
    p.write_bytes(_png(5, 3, raw, interlace=1))
    cases["interlaced"] = p
    assert np.array_equal(np.asarray(Image.open(p)), grey)  # the hand-made file is a valid PNG
    for mode, p in cases.items():
        data, w, h = decode_png(p)
        assert data == p.read_bytes()
        assert (h, w) == mpimg.imread(p).shape[:2], mode
    cut = tmp_path / "cut.png"
    cut.write_bytes(_png(5, 3, raw[:-1], interlace=1))
    # passes of 1x1, 1x1, none, 1x1, 3x1, 2x2 and 5x1 pixels: 2 + 2 + 2 + 4 + 2*3 + 6 = 22 bytes
    with pytest.raises(OutputError, match="holds 21 bytes, the header announces 22"):
        decode_png(cut)


@pytest.mark.slow
def test_every_embedded_figure_decodes(studies, full_report):
    """What the report embeds is what matplotlib's reader decodes (and what the study wrote)."""
    import matplotlib.image as mpimg

    text = full_report.read_text(encoding="utf-8")
    sources = re.findall(r'<img src="data:image/png;base64,([^"]+)"', text)
    assert len(sources) >= 15
    written = {p.read_bytes() for d in studies.values() for p in d.glob("*.png")}
    for s in sources:
        data = base64.b64decode(s)
        assert data in written
        assert mpimg.imread(io.BytesIO(data), format="png").size > 0


def _drop_last_lines(p: Path, n: int) -> None:
    lines = p.read_text(encoding="utf-8").splitlines(keepends=True)
    p.write_text("".join(lines[:-n]), encoding="utf-8")


CUT_TABLES = [
    # study, table, lines dropped from its end (1: one row; more: a whole controller's rows)
    ("det", "summary.csv", 1), ("det", "bounds.csv", 1), ("det", "bounds.csv", 12),
    ("mc", "summary.csv", 1), ("mc", "bounds.csv", 3), ("mc", "runs.csv", 1), ("mc", "runs.csv", 16),
    ("mc", "mc_summary.csv", 1), ("mc", "sensitivity.csv", 1), ("mc", "sensitivity.csv", 18),
    ("sw", "sweep.csv", 1), ("sw", "sweep.csv", 2), ("sw", "recommended.csv", 1),
]


@pytest.mark.slow
@pytest.mark.parametrize("kind, name, n", CUT_TABLES)
def test_a_table_cut_at_a_line_boundary_is_refused(studies, tmp_path, kind, name, n):
    d = _copy(studies[kind], tmp_path / kind)
    _drop_last_lines(d / name, n)
    with pytest.raises(OutputError, match=rf"{re.escape(name)}: incomplete: .* \(the table was cut short\?\)"):
        build_report([d], tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()


@pytest.mark.slow
def test_rows_twice_or_of_unknown_controllers_are_refused(studies, tmp_path):
    d = _copy(studies["det"], tmp_path / "twice")
    lines = (d / "bounds.csv").read_text().splitlines(keepends=True)
    (d / "bounds.csv").write_text("".join(lines + lines[-1:]))
    with pytest.raises(OutputError, match=r"bounds\.csv: corrupt: the row of PDFLU theta_dot tight a_priori "
                                          r"appears twice"):
        build_report([d], tmp_path / "r.html")
    d = _copy(studies["sw"], tmp_path / "stranger")
    text = (d / "recommended.csv").read_text()
    (d / "recommended.csv").write_text(text + text.splitlines()[-1].replace("PDFLU", "PDX", 1) + "\n")
    with pytest.raises(OutputError, match=r"recommended\.csv: has rows of controller 'PDX', which manifest\.json "
                                          r"does not list"):
        build_report([d], tmp_path / "r.html")


@pytest.mark.slow
def test_an_optional_table_is_checked_too(studies, tmp_path):
    """sizing.csv (sweep param --max-fall-probability): one row per controller."""
    d = _copy(studies["sw"], tmp_path / "sized")
    (d / "sizing.csv").write_text("controller,found,key,value,reason\nPD,True,controllers.PD.kd,60,ok\n")
    m = json.loads((d / "manifest.json").read_text())
    m["files"] = sorted(m["files"] + ["sizing.csv"])
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(OutputError, match=r"sizing\.csv: incomplete: no row of PDFLU"):
        build_report([d], tmp_path / "r.html")


@pytest.mark.slow
def test_a_report_inside_a_study_directory_is_refused_at_any_depth(studies, tmp_path):
    s = _copy(studies["det"], tmp_path / "s")
    link = tmp_path / "link"
    link.symlink_to(s, target_is_directory=True)
    for out in (s / "r.html", s / "sub" / "r.html", s / "sub" / "deeper" / "r.html", link / "sub" / "r.html"):
        with pytest.raises(OutputError, match="inside the study output"):
            build_report([s], out)
    assert sorted(p.name for p in s.iterdir()) == sorted(p.name for p in studies["det"].iterdir())
    # nor may a study lie in the figure folder that the report replaces
    inner = _copy(studies["det"], tmp_path / "r_files" / "study")
    with pytest.raises(OutputError, match="lies in|refusing to replace"):
        build_report([inner], tmp_path / "r.html", force=True)
    assert (inner / "manifest.json").is_file()


HOSTILE = ("[x](javascript:alert(1)) ![i](javascript:alert(2)) <script>alert(3)</script> "
           "<javascript:alert(4)> [y][r] `` code `` &lt;b&gt; <img src=x onerror=alert(5)>")


def _hostile_study(studies, tmp_path) -> Path:
    d = _copy(studies["det"], tmp_path / "hostile")
    sc = yaml.safe_load((d / "scenario.resolved.yaml").read_text())
    sc["title"] = "[t](javascript:alert(6))\n# not a heading"
    sc["description"] = "[r]: javascript:alert(7)\n\n" + HOSTILE
    (d / "scenario.resolved.yaml").write_text(yaml.safe_dump(sc, allow_unicode=True))
    w = (d / "warnings.csv").read_text()
    (d / "warnings.csv").write_text(w + 'fall,PD,1.0,,,"~~~ [m](javascript:alert(8)) ``` a|b"\n')
    return d


@pytest.mark.slow
def test_user_text_stays_text_in_the_markdown(studies, tmp_path):
    """A CommonMark renderer (markdown-it, which rich brings) is the reference: nothing of the
    user's text becomes a link, an image or HTML, and the text itself is all still there."""
    markdown_it = pytest.importorskip("markdown_it")
    d = _hostile_study(studies, tmp_path)
    out = tmp_path / "r.html"
    build_report([d], out)
    md = (tmp_path / "r.md").read_text(encoding="utf-8")
    rendered = markdown_it.MarkdownIt("commonmark").enable("table").render(md)
    hrefs = re.findall(r'<a href="([^"]*)"', rendered)
    assert hrefs and all(h.startswith("#") for h in hrefs), [h for h in hrefs if not h.startswith("#")]
    srcs = re.findall(r'<img src="([^"]*)"', rendered)
    assert srcs and all(s.startswith("r_files/") for s in srcs), srcs
    assert "<script" not in rendered and "onerror" not in re.sub(r"&[a-z]+;|&#\d+;", "", "".join(
        re.findall(r"<[^>]+>", rendered)))  # no tag carries it
    assert "<pre>" not in rendered and "<h1>not a heading" not in rendered
    text = html.unescape(re.sub(r"<[^>]+>", "", rendered))
    for piece in ("[x](javascript:alert(1))", "![i](javascript:alert(2))", "<script>alert(3)</script>",
                  "<javascript:alert(4)>", "[y][r]", "&lt;b&gt;", "[r]: javascript:alert(7)",
                  "[t](javascript:alert(6)) # not a heading", "~~~ [m](javascript:alert(8)) ``` a|b"):
        assert piece in text, piece


@pytest.mark.slow
def test_user_text_stays_text_in_the_html(studies, tmp_path):
    d = _hostile_study(studies, tmp_path)
    out = tmp_path / "r.html"
    build_report([d], out)
    text = out.read_text(encoding="utf-8")
    p = _Tags()
    p.feed(text)
    assert [t for t, _ in p.tags].count("script") == 1
    assert all(not a.get("href", "#").lower().lstrip().startswith("javascript") for _, a in p.tags)
    assert not any("onerror" in a for _, a in p.tags)
    assert html.escape("<script>alert(3)</script>", quote=True) in text
    # the policy lets only the page's own script run, by its hash
    script = p.script_bodies[0]
    digest = base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()
    assert f"script-src 'sha256-{digest}'" in text and "unsafe-inline'; base-uri" not in text
    assert "script-src 'unsafe-inline'" not in text


def test_code_spans_hold_any_backticks():
    from escooter_cli.report.document import Code
    from escooter_cli.report.md_render import md_inline

    markdown_it = pytest.importorskip("markdown_it")
    for t in ("a`b", "``x``", "`lead", "trail`", " spaced ", "a|b"):
        for in_table in (False, True):
            md = md_inline([Code(t)], in_table)
            src = f"| h |\n|---|\n| {md} |\n" if in_table else md
            rendered = markdown_it.MarkdownIt("commonmark").enable("table").render(src)
            assert f"<code>{html.escape(t, quote=False)}</code>" in rendered, (t, in_table, md, rendered)


# ----------------------------------------------------------------------------- bugs surface as bugs


@pytest.mark.slow
def test_a_bug_in_a_section_surfaces_as_itself(studies, tmp_path, monkeypatch):
    """Content the report cannot handle is refused by load_study; an exception while building
    the sections is a bug and must not be reworded as "unexpected content" of the study."""
    import escooter_cli.report.deterministic as deterministic

    def broken(*args, **kwargs):
        raise KeyError("a bug")

    monkeypatch.setattr(deterministic, "summary_table", broken)
    with pytest.raises(KeyError, match="a bug"):
        build_report([studies["det"]], tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()


@pytest.mark.slow
def test_a_bug_in_the_unit_lookup_surfaces_as_itself(studies, tmp_path, monkeypatch):
    import escooter_cli.scenario as scenario

    def broken(key):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(scenario, "key_field", broken)
    with pytest.raises(ZeroDivisionError, match="a bug"):
        build_report([studies["mc"]], tmp_path / "r.html")


BAD_CONTENT = [
    # file, change, words of the message
    ("manifest.json", {"controllers": "PD"}, "controllers is 'PD', not a list of controller names"),
    ("manifest.json", {"controllers": ["PD", "PD"]}, "controllers names 'PD' twice"),
    ("manifest.json", {"runs": "many"}, "runs is 'many', not a whole number of at least 1"),
    ("manifest.json", {"seed": 1.5}, "seed is 1.5, not a whole number"),
    ("manifest.json", {"axes": {"kp_Nm_rad": "x"}}, "axes.kp_Nm_rad is 'x', not a list of grid values"),
    ("manifest.json", {"versions": ["numpy"]}, "versions is ['numpy'], not a mapping"),
    ("scenario.resolved.yaml", {"controllers": 5}, "not a valid scenario (controllers:"),
    ("scenario.resolved.yaml", {"inputs": "x"}, "not a valid scenario (inputs:"),
    ("scenario.resolved.yaml", {"description": ["a", "list"]}, "not a valid scenario (description:"),
    ("scenario.resolved.yaml", {"inputs": {"speed": {"type": "table", "file": "/etc/passwd"}}},
     "inputs.speed.file names a table file; a resolved scenario holds its tables inline"),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, change, words", BAD_CONTENT)
def test_content_that_does_not_fit_is_refused_when_loading(studies, tmp_path, name, change, words):
    d = _copy(studies["mc"], tmp_path / "edited")
    p = d / name
    if name.endswith(".json"):
        p.write_text(json.dumps({**json.loads(p.read_text()), **change}))
    else:
        p.write_text(yaml.safe_dump({**yaml.safe_load(p.read_text()), **change}))
    with pytest.raises(OutputError) as exc:
        build_report([d], tmp_path / "r.html")
    assert str(exc.value).startswith(f"{p}: ") and words in str(exc.value), str(exc.value)


@pytest.mark.slow
def test_wrong_types_anywhere_in_the_manifest_or_scenario_are_reported_or_refused(studies, tmp_path):
    """Each manifest entry and each scenario section replaced by a value of another type (or
    removed): the report is built, or refused with an OutputError; nothing else escapes."""
    values = ["x", [], "__removed__"]  # (None reads as absent, like a removed entry)
    outcomes = {"built": 0, "refused": 0}
    for kind in ("mc",):
        d = _copy(studies[kind], tmp_path / kind)
        for name, load, dump in (("manifest.json", json.loads, json.dumps),
                                 ("scenario.resolved.yaml", yaml.safe_load, yaml.safe_dump)):
            original = (d / name).read_text()
            data = load(original)
            for key in data:
                for v in values:
                    changed = {k: x for k, x in data.items() if k != key or v != "__removed__"}
                    if v != "__removed__":
                        changed[key] = v
                    (d / name).write_text(dump(changed))
                    try:
                        build_report([d], tmp_path / "r.html", force=True)
                        outcomes["built"] += 1
                    except OutputError as exc:
                        assert len(str(exc).splitlines()) == 1
                        outcomes["refused"] += 1
            (d / name).write_text(original)
    assert outcomes["built"] > 0 and outcomes["refused"] > 0, outcomes


# ----------------------------------------------------------------------------- packaging


@pytest.mark.slow
def test_the_style_sheet_is_a_file_of_the_installed_package(full_report):
    """The CSS is a resource of escooter_cli.report (CI tests a regular, non-editable install),
    and the page carries it inline."""
    from importlib import resources

    css = resources.files("escooter_cli.report").joinpath("report.css")
    assert css.is_file()
    text = css.read_text(encoding="utf-8")
    assert text.startswith(":root {") and "@media print" in text
    assert f"<style>\n{text}</style>" in full_report.read_text(encoding="utf-8")


@pytest.mark.slow
def test_a_wheel_ships_the_report_package_and_its_style_sheet(tmp_path):
    import sys
    import zipfile

    root = Path(__file__).resolve().parents[1]
    if not (root / "pyproject.toml").is_file():
        pytest.skip("not run from a source checkout")
    src = tmp_path / "src"  # a copy: building in the checkout would leave build/ behind
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(root / name, src / name)
    shutil.copytree(root / "escooter_cli", src / "escooter_cli", ignore=shutil.ignore_patterns("__pycache__"))
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path / "dist"),
                          str(src)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("escooter-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    package = root / "escooter_cli" / "report"
    expected = {f"escooter_cli/report/{p.name}" for p in package.iterdir() if p.suffix in (".py", ".css")}
    assert "escooter_cli/report/report.css" in expected and expected <= names, sorted(expected - names)
