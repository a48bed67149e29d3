"""The figure of `escooter stability`: eigenvalues of the free-steer vehicle against speed.

Drawn with the style and the saving helper of :mod:`escooter_cli.plots` (which owns matplotlib).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .plots import STYLE, plt, save

MODE_STYLE = {"weave": ("C0", "weave"), "capsize": ("C3", "capsize"), "caster": ("C2", "caster"),
              "": ("0.5", "mode not told")}


def eigenvalue_figure(st, title: str = ""):
    """Real parts (top) and imaginary parts (bottom) of the eigenvalues against speed, by
    mode, the self-stable speed range shaded and the weave and capsize speeds marked."""
    with plt.rc_context(STYLE):
        fig, (ax_re, ax_im) = plt.subplots(2, 1, figsize=(7.0, 6.5), sharex=True)
        seen = set()
        for mode, (color, label) in MODE_STYLE.items():
            sel = st.names == mode
            if not sel.any():
                continue
            v = np.broadcast_to(st.speeds[:, None], st.names.shape)[sel]
            lam = st.eigenvalues[sel]
            lab = label if label not in seen else None
            seen.add(label)
            ax_re.plot(v, lam.real, ".", color=color, ms=3, label=lab)
            ax_im.plot(v, lam.imag, ".", color=color, ms=3)
        for ax in (ax_re, ax_im):
            ax.axhline(0.0, color="k", lw=0.6)
            if np.isfinite(st.weave_speed) and np.isfinite(st.capsize_speed):
                ax.axvspan(st.weave_speed, st.capsize_speed, color="C2", alpha=0.08, lw=0)
            for speed, name in ((st.weave_speed, "weave"), (st.capsize_speed, "capsize")):
                if np.isfinite(speed):
                    ax.axvline(speed, color=MODE_STYLE[name][0], lw=0.8, ls="--")
        ax_re.set_ylabel("real part [1/s]")
        ax_im.set_ylabel("imaginary part [rad/s]")
        ax_im.set_xlabel("forward speed v [m/s]")
        notes = []
        if np.isfinite(st.weave_speed):
            notes.append(f"weave speed {st.weave_speed:.4f} m/s")
        if np.isfinite(st.capsize_speed):
            notes.append(f"capsize speed {st.capsize_speed:.4f} m/s")
        ax_re.set_title((title + "\n" if title else "") + "free-steer eigenvalues, linearised about upright "
                        "straight running" + (f"\n{', '.join(notes)} (shaded: self-stable)" if notes else ""))
        ax_re.legend(loc="lower left")
        fig.tight_layout()
    return fig


def stability_figures(st, stem_dir: Path, formats=("png",), register=None, title: str = "") -> list[str]:
    return save(eigenvalue_figure(st, title), stem_dir / "eigenvalues", formats, register)
