"""Command line for figures::

    python -m msrs_torchrl.figures curves RUN_DIR [RUN_DIR ...] [--labels A B ...] [--smooth 5] --out fig.png
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from msrs_torchrl.figures.curves import CURVE_METRICS, plot_training_curves


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m msrs_torchrl.figures", description="Figures of msrs-torchrl runs.")
    sub = parser.add_subparsers(dest="command", required=True)
    curves = sub.add_parser("curves", help="training curves of one or several train.py runs, overlaid")
    curves.add_argument("run_dirs", nargs="+", help="train.py run directories (holding <exp_name>/scalars/*.csv)")
    curves.add_argument("--labels", nargs="+", default=None, help="one legend label per run directory")
    curves.add_argument("--out", default="training_curves.png", help="output image (PNG, PDF, SVG)")
    curves.add_argument("--smooth", type=int, default=1, help="moving-average window in epochs (1: raw)")
    curves.add_argument("--metrics", nargs="+", default=None, help=f"panels (default: {' '.join(CURVE_METRICS)})")
    curves.add_argument("--title", default=None, help="figure title")
    args = parser.parse_args(argv)
    try:
        path = plot_training_curves(args.run_dirs, labels=args.labels, out_path=args.out, smooth=args.smooth,
                                    metrics=args.metrics, title=args.title)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
