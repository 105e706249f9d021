"""Figure helpers shared by every model's plots. Matplotlib is imported inside these functions only (an
optional dependency at import time), and the backend is never changed: a notebook keeps its inline backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["new_figure", "save_figure", "cell_edges"]


def new_figure(ax=None, **subplots_kw):
    """``(figure, axes)``: the figure of ``ax`` when one is given, else a new ``plt.subplots(**subplots_kw)``."""
    if ax is not None:
        return ax.figure, ax
    import matplotlib.pyplot as plt

    return plt.subplots(**subplots_kw)


def save_figure(fig, stem: str | Path, *, dpi: int = 110, close: bool = True) -> list[Path]:
    """Write ``stem``.png (at ``dpi``) and ``stem``.svg; close the figure unless ``close=False``."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in ("png", "svg"):
        p = stem.with_name(f"{stem.name}.{ext}")
        fig.savefig(p, dpi=dpi if ext == "png" else None)
        paths.append(p)
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return paths


def cell_edges(c: np.ndarray) -> np.ndarray:
    """Cell boundaries of the cell-centre coordinates ``c`` (n,) -> (n + 1,), for ``pcolormesh``."""
    c = np.asarray(c, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    d = np.diff(c)
    return np.concatenate([[c[0] - d[0] / 2], c[:-1] + d / 2, [c[-1] + d[-1] / 2]])
