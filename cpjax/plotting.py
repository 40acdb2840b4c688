"""Matplotlib without a display, and PNGs written atomically (the results' plots)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from cpjax.checkpoint import atomic_write_bytes


def finite(values) -> np.ndarray:
    """``values`` (numbers, ``None`` for a NaN or inf read back from results JSON, nested lists) as a
    float array with every non-finite entry NaN: matplotlib leaves those points out of lines, markers,
    error bars and images, and the axes' limits are taken from the finite ones."""
    a = np.asarray(values, dtype=float)  # None -> NaN
    return np.where(np.isfinite(a), a, np.nan)


def fmt(value, spec: str = ".3g") -> str:
    """``value`` formatted with ``spec`` for a label or a printed line; ``"n/a"`` for None, NaN or inf."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    return format(v, spec) if np.isfinite(v) else "n/a"


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str | Path, dpi: int = 120, tight: bool = True) -> None:
    """Lay out ``fig`` (``tight``: ``tight_layout``; else as its gridspec says), write it to ``path``
    as a PNG atomically, and close it."""
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
