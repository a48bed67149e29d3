"""The report's document model: headings, paragraphs, bullet lists, tables, figures and
folded details, with inline parts (code, bold, links, coloured tags). The sections build
these blocks; :mod:`.html_render` and :mod:`.md_render` turn the same blocks into HTML and
Markdown, so both files say the same."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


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
    data: bytes = b""  # the file's content as read and checked when the study was loaded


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


def _figures(blocks: list) -> list[Figure]:
    out = []
    for b in blocks:
        if isinstance(b, Figure):
            out.append(b)
        elif isinstance(b, Details):
            out += _figures(b.blocks)
    return out
