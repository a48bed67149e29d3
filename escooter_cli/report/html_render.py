"""The document as one self-contained HTML page: the CSS inline (from ``report.css`` in
this package), figures as ``data:`` URIs, and a Content-Security-Policy that loads nothing
from elsewhere and runs only the page's own image counter."""

from __future__ import annotations

import base64
import hashlib
import html
from importlib import resources

from .. import __version__
from .document import Br, Bullets, Code, Details, Figure, Heading, Inline, Link, Para, Pre, Strong, Table, Tag


# the page's style sheet, shipped as a file of this package
CSS = resources.files(__package__).joinpath("report.css").read_text(encoding="utf-8")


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


# Only the image counter above may run: the policy names its hash, so no other script
# would, even if one slipped into the page.
CSP = ("default-src 'none'; img-src data:; style-src 'unsafe-inline'; "
       f"script-src 'sha256-{base64.b64encode(hashlib.sha256(LOAD_SCRIPT.encode()).digest()).decode()}'; "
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


def _data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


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
        return (f'<figure id="fig{b.number}"><img src="{_data_uri(b.data)}" alt="{_h(b.alt)}"{size}>'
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
        f"<title>{_h(title)}</title>\n<style>\n{CSS}</style>\n</head>\n<body>\n<main>\n"
        f"{intro_html}\n{toc_html}\n{body}\n<footer>{_h(footer)}</footer>\n</main>\n"
        f"<script>{LOAD_SCRIPT}</script>\n</body>\n</html>\n"
    )
