"""Matplotlib without a display, and PNGs written atomically (the results' plots)."""

from __future__ import annotations

import io
from pathlib import Path

from cpjax.checkpoint import atomic_write_bytes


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
