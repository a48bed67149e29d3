"""Where the report goes and how it is written: the output paths are checked before
anything is read, then every file is written to a temporary sibling and renamed into
place, so that a failure leaves the previous report whole."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import OutputError
from ..outputs import Staging, check_path
from .document import Figure
from .loading import Study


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


def _check_out_of_studies(out: Path, paths: tuple[Path, ...], studies: list[Study]) -> None:
    """No file of the report lies in a study directory (which escooter replaces whole when
    the study is run again), at any depth and through symbolic links, and no study lies in
    the figure folder that the report replaces."""
    for st in studies:
        d = st.path.resolve()
        for p in paths:
            q = p.resolve()
            if q.is_relative_to(d):
                raise OutputError(f"--out {out}: inside the study output {st.path}, which escooter replaces whole "
                                  f"when the study is run again; write the report elsewhere")
            if d.is_relative_to(q):
                raise OutputError(f"--out {out}: the study output {st.path} lies in {p}, which the report would "
                                  f"replace; write the report elsewhere")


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
                (st.tmp(files_p) / f.md_name).write_bytes(f.data)
            st.tmp(md_p).write_text(md_text, encoding="utf-8")
            st.tmp(html_p).write_text(html_text, encoding="utf-8")
        st.commit()
