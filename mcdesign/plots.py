"""Figure helpers shared by every model's plots. Matplotlib is imported inside these functions only (an
optional dependency at import time), and the backend is never changed: a notebook keeps its inline backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import ConfigError

__all__ = ["new_figure", "save_figure", "cell_edges", "axis_positions", "draw_no_hover", "legend_outside", "heatmap",
           "line_plot", "NO_HOVER_LABEL"]

#: The legend text of the cells without a hover solution, drawn by :func:`draw_no_hover` on every map.
NO_HOVER_LABEL = "no hover solution"


def new_figure(ax=None, **subplots_kw):
    """``(figure, axes)``: the figure of ``ax`` when one is given, else a new ``plt.subplots(**subplots_kw)``."""
    if ax is not None:
        return ax.figure, ax
    import matplotlib.pyplot as plt

    return plt.subplots(**subplots_kw)


def save_figure(fig, stem: str | Path, *, dpi: int = 110, close: bool = True) -> list[Path]:
    """Write ``stem``.png (at ``dpi``) and ``stem``.svg, cropped to everything drawn (no clipped label or legend);
    close the figure unless ``close=False``."""
    stem = Path(stem)
    paths = []
    try:
        stem.parent.mkdir(parents=True, exist_ok=True)
        for ext in ("png", "svg"):
            p = stem.with_name(f"{stem.name}.{ext}")
            fig.savefig(p, dpi=dpi if ext == "png" else None, bbox_inches="tight", pad_inches=0.08)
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


def axis_positions(values) -> tuple[np.ndarray, list[str] | None]:
    """``(positions, tick labels)`` of a coordinate on a figure axis: numbers stay where they are (labels None);
    categories (strings such as ``principal``, ``entries``) are placed at 0, 1, 2, ... and labelled by name."""
    v = np.asarray(values)
    if np.issubdtype(v.dtype, np.number) or v.dtype == bool:
        return v.astype(float), None
    return np.arange(v.size, dtype=float), [str(a) for a in v]


def draw_no_hover(ax, x_edges: np.ndarray, y_edges: np.ndarray, no_hover: np.ndarray):
    """Draw the cells without a hover solution (``no_hover`` (ny, nx), True where none) hatched grey over a
    map with cell boundaries ``x_edges`` (nx + 1,) and ``y_edges`` (ny + 1,). Every map draws them this one way;
    returns the legend handle, or None when every cell hovers."""
    from matplotlib import colors
    from matplotlib.patches import Patch

    no = np.asarray(no_hover, bool)
    if not no.any():
        return None
    grey = ax.pcolor(x_edges, y_edges, np.ma.masked_where(~no, no.astype(float)), cmap=colors.ListedColormap(["0.88"]),
                     shading="flat")
    grey.set_hatch("////")
    grey.set_edgecolor("0.55")
    grey.set_linewidth(0.0)
    return Patch(facecolor="0.88", hatch="////", edgecolor="0.3", label=NO_HOVER_LABEL)


def legend_outside(ax, handles=None, *, ncol: int = 1, fontsize: float = 7):
    """The legend of ``ax`` below its axes (outside the data area, so that no cell is covered); ``handles``
    default to the axes' labelled artists. Layout engines (constrained, tight, ``bbox_inches="tight"``) make
    room for it."""
    kw = {} if handles is None else {"handles": handles}
    return ax.legend(**kw, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=ncol, fontsize=fontsize,
                     frameon=False, borderaxespad=0.0)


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


def _is_count(ds, var: str) -> bool:
    """Counts and fractions of counts (failures, failure fractions): drawn from a zero baseline, negative
    entries (no Monte Carlo) missing."""
    return np.issubdtype(ds[var].dtype, np.integer) or any(w in var for w in ("failure", "count", "fraction"))


def _values(ds, da, var: str) -> np.ndarray:
    v = np.asarray(da.values, dtype=float)
    return np.where(v < 0, np.nan, v) if _is_count(ds, var) else v


def _coord_text(d: str, v) -> str:
    return f"{d} = {v:g}" if np.issubdtype(np.asarray(v).dtype, np.number) else f"{d} = {v}"


def _title(ds, var: str, note: str) -> str:
    head = _label(ds, var)
    title = ds.attrs.get("title")
    return (f"{title}: {head}" if title else head) + (f"\n({note})" if note else "")


def heatmap(ds, var: str, *, x: str, y: str, facet: str | None = None, ax=None):
    """``ds[var]`` over the dims ``x`` and ``y`` of an N-D results Dataset, one panel per value of ``facet``
    (other dims at their first value, named in the title). Categorical dims (strings) get one labelled column
    or row per value; counts and fractions start their colour scale at 0 (negative counts, no Monte Carlo, are
    missing); where the Dataset has ``hover_ok`` on the same dims, cells without hover are drawn by
    :func:`draw_no_hover`. Returns the Figure."""
    import matplotlib.pyplot as plt

    for d in (x, y) + ((facet,) if facet else ()):
        if d not in ds[var].dims:
            raise ValueError(f"{var} has no dim {d!r} (dims: {', '.join(ds[var].dims)})")
    keep = (x, y) + ((facet,) if facet else ())
    da, note = _pick(ds[var], keep)
    hover = None
    if "hover_ok" in ds and set(ds["hover_ok"].dims) <= set(ds[var].dims):
        hover = _pick(ds["hover_ok"].broadcast_like(ds[var]), keep)[0]
    facets = list(range(da.sizes[facet])) if facet else [None]
    if ax is not None and len(facets) > 1:
        raise ValueError("a faceted heatmap needs its own figure (ax=None)")
    if ax is None:
        fig, axes = plt.subplots(1, len(facets), figsize=(4.6 * len(facets) + 1.2, 4.4), squeeze=False,
                                 constrained_layout=True)
        axes = list(axes[0])
    else:
        fig, axes = ax.figure, [ax]
    vals = _values(ds, da, var)
    finite = vals[np.isfinite(vals)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if _is_count(ds, var):
        lo = 0.0
    xs, xticks = axis_positions(ds[x].values)
    ys, yticks = axis_positions(ds[y].values)
    xe, ye = cell_edges(xs), cell_edges(ys)
    mesh, handles = None, []
    for a, i in zip(axes, facets):
        sel = (lambda t: t) if i is None else (lambda t, i=i: t.isel({facet: i}))
        z = _values(ds, sel(da).transpose(y, x), var)
        mesh = a.pcolormesh(xe, ye, np.ma.masked_invalid(z), vmin=lo, vmax=hi if hi > lo else lo + 1,
                            cmap="magma_r" if "fail" in var else "viridis", shading="flat")
        if hover is not None:
            h = draw_no_hover(a, xe, ye, ~np.asarray(sel(hover).transpose(y, x).values, bool))
            if h is not None and not handles:
                handles.append(h)
        if xticks is not None:
            a.set_xticks(xs, xticks)
        if yticks is not None:
            a.set_yticks(ys, yticks)
        a.set_xlabel(_label(ds, x))
        a.set_ylabel(_label(ds, y))
        if i is not None:
            a.set_title(_coord_text(facet, ds[facet].values[i]), fontsize=9)
    cb = fig.colorbar(mesh, ax=axes, shrink=0.9)
    cb.set_label(_label(ds, var))
    if handles:
        legend_outside(axes[0], handles)
    fig.suptitle(_title(ds, var, note), fontsize=10)
    return fig


def line_plot(ds, var: str, *, x: str, ax=None):
    """``ds[var]`` against the dim ``x``, one line per value of the next dim that varies, with the 95 % band
    of ``{var}_lower``/``{var}_upper`` when the Dataset has them; counts and fractions from a zero baseline
    (negative counts, no Monte Carlo, missing); a categorical ``x`` gets one labelled tick per value. Returns the
    Figure."""
    if x not in ds[var].dims:
        raise ValueError(f"{var} has no dim {x!r} (dims: {', '.join(ds[var].dims)})")
    other = next((d for d in ds[var].dims if d != x and ds.sizes[d] > 1), None)
    keep = (x,) + ((other,) if other else ())
    da, note = _pick(ds[var], keep)
    bands = [f"{var}_lower", f"{var}_upper"]
    lo_hi = [_pick(ds[b], keep)[0] for b in bands] if all(b in ds for b in bands) else None
    fig, ax = new_figure(ax, figsize=(6.4, 4.4), constrained_layout=True)
    xs, xticks = axis_positions(ds[x].values)
    for i in range(da.sizes[other]) if other else [None]:
        sel = (lambda a: a) if i is None else (lambda a, i=i: a.isel({other: i}))
        label = None if i is None else _coord_text(other, ds[other].values[i])
        (line,) = ax.plot(xs, _values(ds, sel(da), var), marker="o", ms=3, label=label)
        if lo_hi is not None:
            ax.fill_between(xs, np.asarray(sel(lo_hi[0]).values, float), np.asarray(sel(lo_hi[1]).values, float),
                            color=line.get_color(), alpha=0.2, lw=0, label="95 % interval" if i in (None, 0) else None)
    if xticks is not None:
        ax.set_xticks(xs, xticks)
    if _is_count(ds, var):
        ax.set_ylim(bottom=0.0)
    ax.set_xlabel(_label(ds, x))
    ax.set_ylabel(_label(ds, var))
    ax.grid(alpha=0.3)
    if other or lo_hi is not None:
        legend_outside(ax, ncol=2)
    ax.set_title(_title(ds, var, note), fontsize=9)
    return fig
