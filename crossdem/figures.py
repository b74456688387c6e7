"""Figures: matplotlib without a display, and saving that never leaves half a PNG.

``pyplot()`` imports matplotlib with the Agg backend; ``save_figure(fig, path, dpi)`` writes beside
the target (``name.tmp<pid>.png``) and renames, then closes the figure.
"""
from __future__ import annotations

import os
from pathlib import Path


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


COLORS = {"reference": "k", "yade": "tab:red", "liggghts": "tab:blue", "pymunk": "tab:green"}


def save_figure(fig, path, dpi: int = 100) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}{path.suffix}")   # savefig reads the suffix
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        pyplot().close(fig)
        if tmp.exists():
            tmp.unlink()
    return path
