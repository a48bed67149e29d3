"""Study reports: one self-contained HTML file (and a Markdown twin) of study outputs.

``escooter report DIR [DIR ...] --out FILE.html`` reads the output directories written by
``escooter simulate`` (deterministic or Monte Carlo), ``escooter sweep`` and
``escooter stability`` and writes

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

The package's modules follow these steps: :mod:`.loading` (reading and checking the
directories), :mod:`.formatting` (numbers and labels), :mod:`.trust` (runs not computed,
steps the step check flags: what a section says first), :mod:`.scenario_text` (with the
plant), one section per study kind (:mod:`.deterministic`, :mod:`.montecarlo` with
:mod:`.sobol` and :mod:`.rare`, :mod:`.sweep`, :mod:`.stability`) and :mod:`.provenance`,
all building blocks of :mod:`.document`; :mod:`.html_render` and
:mod:`.md_render` render them, :mod:`.writing` puts the files in place and :mod:`.build`
ties it together.
"""

from .build import build_report
from .loading import Study, load_study

__all__ = ["Study", "build_report", "load_study"]
