"""The document as Markdown, with its figures linked relative to the file. Text from a
study is escaped so that it shows as written: no link, image, HTML or block of its own."""

from __future__ import annotations

import re
from urllib.parse import quote

from .document import Br, Bullets, Code, Details, Figure, Heading, Inline, Link, Para, Pre, Strong, Table, Tag


def _md_line(t: str) -> str:
    """Escape what would make a line a block of its own kind: a heading, quote, list item,
    thematic break, fenced code, table or link reference definition (the text stays as it
    reads)."""
    t = t.lstrip(" \t")  # four spaces would make it code
    t = re.sub(r"^(\d+)([.)])", r"\1\\\2", t)  # "1." and "1)" start ordered lists
    return re.sub(r"^([#>+\-=_~|\[])", r"\\\1", t)


def _md_escape(text: str, in_table: bool = False, line_start: bool = False) -> str:
    """Text as Markdown shows it literally: no emphasis, code, link, image, HTML or entity
    forms, and on one line (a line break in user text would start a block)."""
    t = (text.replace("\\", "\\\\").replace("*", "\\*").replace("`", "\\`").replace("&", "&amp;")
         .replace("<", "&lt;"))
    # a link or image needs "](" or "][" (a reference definition "[x]:" only begins a line:
    # _md_line): brackets alone stay as they are
    t = re.sub(r"\](?=[(\[])", r"\\]", t)
    t = " ".join(t.splitlines()) if "\n" in t or "\r" in t else t
    if line_start and not in_table:
        t = _md_line(t)
    if in_table:
        t = t.replace("|", "\\|")
    return t


def _md_code(text: str, in_table: bool) -> str:
    """A code span holding ``text`` literally, whatever backticks it contains."""
    txt = " ".join(text.splitlines()) if "\n" in text or "\r" in text else text
    if in_table:
        txt = txt.replace("|", "\\|")
    fence = "`" * (max((len(r) for r in re.findall(r"`+", txt)), default=0) + 1)
    pad = " " if txt[:1] in ("`", " ") or txt[-1:] in ("`", " ") else ""
    return f"{fence}{pad}{txt}{pad}{fence}"


def md_inline(parts: list[Inline], in_table: bool = False, line_start: bool = False) -> str:
    """Inline parts as Markdown; ``line_start``: they begin a line (a paragraph, a list item),
    where text must not read as the start of another block."""
    out = []
    at_start = line_start and not in_table
    for p in parts:
        if isinstance(p, Code):
            out.append(_md_code(p.text, in_table))
        elif isinstance(p, (Strong, Tag)):
            out.append(f"**{_md_escape(p.text, in_table)}**")
        elif isinstance(p, Link):
            out.append(f"[{_md_escape(p.text, in_table)}](#{p.anchor})")
        elif isinstance(p, Br):
            out.append("<br>" if in_table else "  \n")
            at_start = not in_table
            continue
        else:
            t = _md_escape(str(p), in_table)
            out.append(_md_line(t) if at_start else t)
            if not t:
                continue
        at_start = False
    return "".join(out)


def md_block(b, files_dir: str) -> str:
    if isinstance(b, Heading):
        return f'<a id="{b.anchor}"></a>\n\n{"#" * b.level} {_md_escape(b.text)}'
    if isinstance(b, Para):
        return md_inline(b.parts, line_start=True)
    if isinstance(b, Bullets):
        return "\n".join(f"- {md_inline(i, line_start=True)}" for i in b.items)
    if isinstance(b, Pre):
        # a fence longer than any run of backticks in the text, so that no line of it closes the block
        fence = "`" * max(3, max((len(r) for r in re.findall(r"`+", b.text)), default=0) + 1)
        return f"{fence}\n{b.text}\n{fence}"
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
            lines.append("\n" + md_inline(n, line_start=True))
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
