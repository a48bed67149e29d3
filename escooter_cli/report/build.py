"""Building the report: one section per study directory, the introduction and the reading
guide, then both renderings written together."""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from .. import __version__
from . import trust
from ..errors import OutputError
from .common import _figure
from .deterministic import _glance_det, deterministic_section
from .document import Builder, Bullets, Code, Details, Figure, Heading, Link, P, Para, Strong, Table, _figures, cell
from .formatting import DASH, _float, fdate, fnum
from .html_render import render_html
from .loading import KNOWN_TABLES, Study, load_study
from .md_render import render_md
from .montecarlo import _glance_mc, montecarlo_section
from .plants import comparable_groups, comparison_section, plant_of, sizing_groups, sizing_section
from .provenance import provenance_table
from .scenario_text import parameter_table, scenario_sentences, uncertainty_blocks
from .recover import recover_glance, recover_section
from .stability import stability_glance, stability_scenario, stability_section
from .sweep import _glance_sweep, _sweep_axis, sweep_section
from .tune import _glance_tune, tune_section
from .writing import _check_out, _check_out_of_studies, _commit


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


@dataclass(frozen=True)
class StudyKind:
    """How the report shows one kind of study (``Study.kind``): the one place a kind is
    registered; :data:`KINDS` maps each kind to it."""

    words: str                                      # the kind in the list of studies
    heading: Callable[[Study], str]                 # the kind in its section's heading
    headline: Callable[[Study], list]               # runs not computed, steps flagged (trust)
    glance: Callable[[Study], list]                 # the results at a glance
    scenario: Callable[[Study], list]               # the blocks describing its scenario
    section: Callable[[Study, int, Builder], None]  # its results


def _scenario(*extra: Callable[[Study], list]) -> Callable[[Study], list]:
    """The scenario described in sentences and a parameter table, then ``extra``'s blocks."""
    def blocks(st: Study) -> list:
        return [*scenario_sentences(st.scenario), parameter_table(st.scenario), *(b for f in extra for b in f(st))]
    return blocks


def _sweep_heading(st: Study) -> str:
    kind, _ = _sweep_axis(st)
    return "gain sweep (K_p × K_d)" if kind == "gains" else f"parameter sweep ({st.manifest.get('key')})"


def _montecarlo_section(st: Study, idx: int, b: Builder) -> None:
    montecarlo_section(st, idx, b)
    deterministic_section(st, idx, b, nominal=True)


KINDS: dict[str, StudyKind] = {
    "deterministic": StudyKind(
        "deterministic simulation", lambda st: "deterministic simulation",
        lambda st: trust.deterministic_headline(st, nominal=False), _glance_det, _scenario(), deterministic_section),
    "montecarlo": StudyKind(
        "Monte Carlo study", lambda st: "Monte Carlo study", trust.montecarlo_headline,
        lambda st: _glance_mc(st) + _glance_det(st, True)[1:],
        _scenario(lambda st: uncertainty_blocks(st.scenario, st.manifest)), _montecarlo_section),
    "sweep": StudyKind(
        "sweep", _sweep_heading, trust.sweep_headline, _glance_sweep,
        _scenario(lambda st: [P("The sweep changes the swept values of this scenario; all else is as listed.")]),
        sweep_section),
    "tune": StudyKind(
        "tuning under a chance constraint", lambda st: "tuning under a chance constraint", lambda st: [], _glance_tune,
        _scenario(lambda st: uncertainty_blocks(st.scenario, st.manifest), lambda st: [
            P("The tuning changes the gains of the tuned controllers and fixes the analysis window for every "
              "design (below); its design sample draws the distributions above as stated, its verification "
              "sample draws them again with another seed and independent random sampling; all else is as "
              "listed.")]),
        tune_section),
    "stability": StudyKind(
        "free-steer stability", lambda st: "free-steer stability", lambda st: [], stability_glance,
        lambda st: stability_scenario(st.scenario), stability_section),
    "recover": StudyKind(
        "recoverable lean", lambda st: "recoverable lean", lambda st: [], recover_glance,
        _scenario(lambda st: [P("As run: straight running (no steering), each run from its own initial state; all "
                                "else is as listed.")]),
        recover_section),
}


def study_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    kind = KINDS[st.kind]
    b.heading(2, f"{idx}. {st.title}: {kind.heading(st)}", a)
    b.add(P("Directory ", Code(str(st.path)), f", written {fdate(st.manifest.get('created_utc'))} by ",
            Code(str(st.manifest.get("command", "escooter"))), "."))
    alert = kind.headline(st)
    if alert:
        b.add(Bullets(alert, cls="alert"))
    b.add(Bullets(kind.glance(st), cls="glance"))
    b.heading(3, "Scenario", f"{a}-scenario")
    if st.scenario is not None:
        b.add(*kind.scenario(st))
    kind.section(st, idx, b)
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
             " (no finite bound exists), ", Strong("not computed"), " (the run's state became non-finite), ",
             Strong("not judged"), " (the step check flags the time step as inaccurate). Margin = bound − "
             "measured."],
            ["Status of a run: ok, fell (|θ| passed the fall angle: a result), ", Strong("NOT COMPUTED"),
             " (the state became non-finite: a numerical failure, not a fall; none of its numbers is a result, and it "
             "is counted apart from the falls). The step check (README, \u201cNumerical trust\u201d) flags a time "
             "step at which RK4 is stable but not accurate for the linearised loop (|λh| ≥ 1)."],
            ["Monte Carlo probabilities carry 95 % Wilson intervals; quantiles (5 %, median, 95 %, 99 %) are over "
             "the runs."],
        ]),
    ]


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
    _check_out_of_studies(out, (html_p, md_p, files_p), studies)

    b = Builder()
    # load_study refused whatever does not fit what escooter writes; an exception from here
    # on is a bug of the report, and surfaces as one
    for i, st in enumerate(studies, 1):
        study_section(st, i, b)
    groups = comparable_groups(studies)
    for k, idx in enumerate(groups):
        comparison_section(studies, idx, len(studies) + k + 1, b)
    sizings = sizing_groups(studies)
    for k, idx in enumerate(sizings):
        sizing_section(studies, idx, len(studies) + len(groups) + k + 1, b)
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    if len(studies) == 1:
        title = f"{studies[0].title}: escooter report"
    else:
        title = f"escooter report: {len(studies)} studies"
    intro: list = [Heading(1, title, "top")]
    listing = []
    for i, st in enumerate(studies, 1):
        kind = KINDS[st.kind]
        plant = f"plant {plant_of(st)}, " if st.kind != "stability" else ""
        listing.append([Link(f"{i}. {st.title}", f"s{i}"), f" ({kind.words}, {plant}", Code(str(st.path)), ")"]
                       + trust.flag(kind.headline(st)))
    for k, idx in enumerate(groups):
        n = len(studies) + k + 1
        listing.append([Link(f"{n}. Plants compared: {studies[idx[0]].title}", f"plants{n}"),
                        f" ({', '.join(plant_of(studies[i]) for i in idx)}, side by side)"])
    for k, idx in enumerate(sizings):
        n = len(studies) + len(groups) + k + 1
        listing.append([Link(f"{n}. Sizing compared: {studies[idx[0]].manifest.get('key')}", f"plants{n}"),
                        f" ({', '.join(plant_of(studies[i]) for i in idx)}, side by side)"])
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
