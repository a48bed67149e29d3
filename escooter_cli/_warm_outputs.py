"""Imported by the fork server of local worker processes that write a Monte Carlo study's
figures and larger tables (:func:`escooter_cli.outputs.output_job`): Matplotlib with the
figures' module, its fonts loaded by drawing one text, and the modules that the study's
pickled figure data needs (:func:`escooter_cli.outputs.figure_data`), so that each worker forks with them in (shared) memory instead of importing
them itself after the runs."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from . import outputs, plots, scenario, store  # noqa: E402, F401


def _warm() -> None:
    with plt.rc_context(plots.STYLE):
        fig = plt.figure(figsize=(1, 1))
        fig.text(0.5, 0.5, "0.5 [deg]")
        fig.canvas.draw()
        plt.close(fig)


_warm()
