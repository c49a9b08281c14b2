"""Figures, drawn with matplotlib's Agg backend (no display needed).

* :func:`plot_training_curves` -- training curves of runs, overlaid (``python -m msrs_torchrl.figures curves``);
* :func:`plot_reconfiguration`, :func:`animate_reconfiguration` -- a reconfiguration as 3D cubes, PNG and GIF;
* :func:`plot_evaluation_summary` -- success per round and extra moves over the optimum;
* :func:`plot_sweep` -- success against the swept value of a multirun.
"""

from msrs_torchrl.figures import style  # noqa: F401  (selects the Agg backend first)
from msrs_torchrl.figures.curves import (
    CURVE_METRICS,
    find_scalars_dir,
    plot_training_curves,
    read_scalars,
)
from msrs_torchrl.figures.reconfiguration import animate_reconfiguration, plot_reconfiguration
from msrs_torchrl.figures.summary import plot_evaluation_summary
from msrs_torchrl.figures.sweep import plot_sweep

__all__ = [
    "CURVE_METRICS",
    "find_scalars_dir",
    "read_scalars",
    "plot_training_curves",
    "plot_reconfiguration",
    "animate_reconfiguration",
    "plot_evaluation_summary",
    "plot_sweep",
]
