"""escooter report: one self-contained HTML file and a Markdown twin of study outputs.

Small studies (a 4 s paper run, a 16-run Monte Carlo, a 2 x 2 gain sweep) are written once
per module; every test reads them. The browser test renders a report in headless
Chromium and is skipped where Chromium is not installed.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest
from typer.testing import CliRunner

from escooter_cli.cli import app
from escooter_cli.errors import OutputError
from escooter_cli.outputs import FORMAT_VERSION
from escooter_cli.report import build_report, fnum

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
    assert m["command"].split()[1] in sec  # 'simulate'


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


def test_a_failed_write_leaves_the_previous_report_whole(studies, tmp_path, monkeypatch):
    import escooter_cli.report as report

    out = tmp_path / "r.html"
    build_report([studies["det"]], out)
    before = {p.name: p.read_bytes() for p in (out, tmp_path / "r.md")}
    figures = sorted(p.name for p in (tmp_path / "r_files").iterdir())
    real = report.os.replace

    def failing(src, dst):
        if Path(dst) == out and ".tmp-" in Path(src).name:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(report.os, "replace", failing)
    with pytest.raises(OutputError, match="No space left on device"):
        build_report([studies["sw"]], out, force=True)
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in (out, tmp_path / "r.md")} == before
    assert sorted(p.name for p in (tmp_path / "r_files").iterdir()) == figures
    assert leftovers(tmp_path) == ["r.html", "r.md", "r_files"]


def test_a_figure_folder_holding_other_files_is_never_replaced(studies, tmp_path, cli):
    out = tmp_path / "r.html"
    (tmp_path / "r_files").mkdir()
    (tmp_path / "r_files" / "notes.txt").write_text("mine")
    res = cli("report", studies["det"], "--out", out, "--force")
    assert res.exit_code == 2 and "refusing to replace" in res.stderr
    assert (tmp_path / "r_files" / "notes.txt").read_text() == "mine" and not out.exists()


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
