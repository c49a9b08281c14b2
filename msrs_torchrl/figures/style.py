"""Shared figure plumbing: the Agg backend (no display needed) and saving."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import matplotlib

# Agg (files only, no display), unless the user already chose a backend (MPLBACKEND, or
# pyplot imported first, e.g. in a notebook).
if "matplotlib.pyplot" not in sys.modules and not os.environ.get("MPLBACKEND"):
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402


def save_figure(fig, out_path, **kwargs) -> Path:
    """Save ``fig`` to ``out_path`` (folders created), close it and return the path."""
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=kwargs.pop("dpi", 120), **kwargs)
    plt.close(fig)
    return out_path
