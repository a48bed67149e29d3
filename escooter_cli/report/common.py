"""What every study section uses: the study's figures, its controllers and its notes."""

from __future__ import annotations

from .document import Bullets, Code, Figure, P
from .loading import Study


def _figure(st: Study, idx: int, name: str, caption: str, alt: str) -> Figure | None:
    if name not in st.images:
        return None
    im = st.images[name]
    return Figure(im.path, caption, alt, im.width, im.height, md_name=f"s{idx}_{name}", data=im.data)


def _controllers(st: Study) -> list[str]:
    names = st.manifest.get("controllers")
    if isinstance(names, list) and names:
        return [str(n) for n in names]
    for t in ("summary.csv", "sweep.csv"):
        f = st.table(t)
        if f is not None:
            return list(dict.fromkeys(f["controller"]))
    return []


def _lean_controllers(st: Study) -> list[str]:
    ctrls = (st.scenario or {}).get("controllers") or []
    return [str(c.get("name")) for c in ctrls if isinstance(c, dict) and c.get("reference") == "lean"]


def _notes(st: Study, name: str) -> list:
    lines = [line.strip() for line in st.texts.get(name, "").splitlines() if line.strip()]
    if not lines:
        return []
    return [P("Notes recorded with the study (", Code(name), "):"), Bullets([[line] for line in lines])]
