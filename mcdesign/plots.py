"""Figure helpers shared by every model's plots. Matplotlib is imported inside these functions only (an
optional dependency at import time), and the backend is never changed: a notebook keeps its inline backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import ConfigError

__all__ = ["new_figure", "save_figure", "cell_edges", "heatmap", "line_plot"]


def new_figure(ax=None, **subplots_kw):
    """``(figure, axes)``: the figure of ``ax`` when one is given, else a new ``plt.subplots(**subplots_kw)``."""
    if ax is not None:
        return ax.figure, ax
    import matplotlib.pyplot as plt

    return plt.subplots(**subplots_kw)


def save_figure(fig, stem: str | Path, *, dpi: int = 110, close: bool = True) -> list[Path]:
    """Write ``stem``.png (at ``dpi``) and ``stem``.svg; close the figure unless ``close=False``."""
    stem = Path(stem)
    paths = []
    try:
        stem.parent.mkdir(parents=True, exist_ok=True)
        for ext in ("png", "svg"):
            p = stem.with_name(f"{stem.name}.{ext}")
            fig.savefig(p, dpi=dpi if ext == "png" else None)
            paths.append(p)
    except (IsADirectoryError, NotADirectoryError, PermissionError, FileExistsError) as e:
        raise ConfigError(str(e.filename or stem), f"cannot write the figure there ({e.strerror}); move what is "
                          f"in the way, or write elsewhere") from None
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


def _label(ds, name: str) -> str:
    a = ds[name].attrs if name in ds.variables else {}
    text = a.get("long_name", name)
    units = a.get("units")
    return f"{text} [{units}]" if units not in (None, "", "1") else text


def _pick(da, keep: tuple):
    """``da`` with every dim outside ``keep`` reduced to its first entry; the dropped selections as text."""
    fixed = {d: 0 for d in da.dims if d not in keep}
    note = ", ".join(f"{d}={da[d].values[0]:g}" if d in da.coords and np.issubdtype(da[d].dtype, np.number)
                     else f"{d}[0]" for d in fixed if da.sizes[d] > 1)
    return da.isel(fixed), note


def heatmap(ds, var: str, *, x: str, y: str, facet: str | None = None, ax=None):
    """``ds[var]`` over the dims ``x`` and ``y`` of an N-D results Dataset, one panel per value of ``facet``
    (other dims at their first value, named in the title). Returns the Figure."""
    import matplotlib.pyplot as plt

    for d in (x, y) + ((facet,) if facet else ()):
        if d not in ds[var].dims:
            raise ValueError(f"{var} has no dim {d!r} (dims: {', '.join(ds[var].dims)})")
    da, note = _pick(ds[var], (x, y) + ((facet,) if facet else ()))
    facets = list(range(da.sizes[facet])) if facet else [None]
    if ax is not None and len(facets) > 1:
        raise ValueError("a faceted heatmap needs its own figure (ax=None)")
    if ax is None:
        fig, axes = plt.subplots(1, len(facets), figsize=(4.6 * len(facets) + 1.2, 4.2), squeeze=False,
                                 constrained_layout=True)
        axes = list(axes[0])
    else:
        fig, axes = ax.figure, [ax]
    vals = np.asarray(da.values, dtype=float)
    finite = vals[np.isfinite(vals)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    mesh = None
    for a, i in zip(axes, facets):
        sub = da if i is None else da.isel({facet: i})
        z = np.asarray(sub.transpose(y, x).values, dtype=float)
        xs, ys = np.asarray(ds[x].values, float), np.asarray(ds[y].values, float)
        mesh = a.pcolormesh(cell_edges(xs), cell_edges(ys), np.ma.masked_invalid(z), vmin=lo, vmax=hi if hi > lo else lo + 1,
                            cmap="magma_r" if "fail" in var else "viridis", shading="flat")
        a.set_xlabel(_label(ds, x))
        a.set_ylabel(_label(ds, y))
        if i is not None:
            fv = ds[facet].values[i]
            a.set_title(f"{facet} = {fv:g}" if np.issubdtype(np.asarray(fv).dtype, np.number) else f"{facet} = {fv}",
                        fontsize=9)
    cb = fig.colorbar(mesh, ax=axes, shrink=0.9)
    units = ds[var].attrs.get("units")
    cb.set_label(var + (f" [{units}]" if units not in (None, "", "1") else ""))
    fig.suptitle(f"{_label(ds, var)}" + (f" ({note})" if note else ""), fontsize=10)
    return fig


def line_plot(ds, var: str, *, x: str, ax=None):
    """``ds[var]`` against the dim ``x``, one line per value of the next dim that varies, with the 95 % band
    of ``{var}_lower``/``{var}_upper`` when the Dataset has them. Returns the Figure."""
    if x not in ds[var].dims:
        raise ValueError(f"{var} has no dim {x!r} (dims: {', '.join(ds[var].dims)})")
    other = next((d for d in ds[var].dims if d != x and ds.sizes[d] > 1), None)
    keep = (x,) + ((other,) if other else ())
    da, note = _pick(ds[var], keep)
    bands = [f"{var}_lower", f"{var}_upper"]
    lo_hi = [_pick(ds[b], keep)[0] for b in bands] if all(b in ds for b in bands) else None
    fig, ax = new_figure(ax, figsize=(6.4, 4.2), constrained_layout=True)
    xs = np.asarray(ds[x].values, float)
    for i in range(da.sizes[other]) if other else [None]:
        sel = (lambda a: a) if i is None else (lambda a, i=i: a.isel({other: i}))
        v = None if i is None else ds[other].values[i]
        label = None if i is None else (f"{other} = {v:g}" if np.issubdtype(np.asarray(v).dtype, np.number)
                                        else f"{other} = {v}")
        (line,) = ax.plot(xs, np.asarray(sel(da).values, float), marker="o", ms=3, label=label)
        if lo_hi is not None:
            ax.fill_between(xs, np.asarray(sel(lo_hi[0]).values, float), np.asarray(sel(lo_hi[1]).values, float),
                            color=line.get_color(), alpha=0.2, lw=0, label="95 % interval" if i in (None, 0) else None)
    ax.set_xlabel(_label(ds, x))
    ax.set_ylabel(_label(ds, var))
    ax.grid(alpha=0.3)
    if other or lo_hi is not None:
        ax.legend(fontsize=7)
    if note:
        ax.set_title(note, fontsize=8)
    return fig
