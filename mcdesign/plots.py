"""Figure helpers shared by every model's plots. Matplotlib is imported inside these functions only (an
optional dependency at import time), and the backend is never changed: a notebook keeps its inline backend.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from .config import ConfigError

__all__ = ["preload", "new_figure", "save_figure", "cell_edges", "cell_of", "axis_positions", "cell_mesh", "cell_rectangles",
           "draw_cells", "draw_no_hover", "legend_outside", "heatmap", "line_plot", "annotate_cells", "vehicles_per_cell",
           "NO_HOVER_LABEL", "RASTER_CELLS", "ANNOTATED_CELLS", "TICK_EVERY_VALUE"]

#: The legend text of the cells without a hover solution, drawn by :func:`draw_no_hover` on every map.
NO_HOVER_LABEL = "no hover solution"

RASTER_CELLS = 10_000
"""Maps of more cells than this are drawn as an image in vector files (``rasterized``: an SVG embeds them as one
picture at the figure's dpi); smaller maps stay vector cells. A vector 0.001 m Fig. 6 (145,000 cells) is a 38 MB
SVG."""


def preload() -> None:
    """Import pyplot and the Agg renderer and draw one small text with mathtext: the imports, fonts and parsers
    that the first figure of a process otherwise loads before its first pixel (about 1-2 s). Nothing happens
    without matplotlib. :func:`mcdesign.sweeps.run_sweep` runs it in a background thread while the stages
    compute; matplotlib is not thread-safe, so nothing may draw until it returns."""
    try:
        import matplotlib.pyplot  # noqa: F401 - the figures are made through pyplot
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return
    fig = Figure(figsize=(1.0, 1.0))
    fig.text(0.5, 0.5, "$10^{-7}$ [m]")
    FigureCanvasAgg(fig).draw()


def new_figure(ax=None, **subplots_kw):
    """``(figure, axes)``: the figure of ``ax`` when one is given, else a new ``plt.subplots(**subplots_kw)``."""
    if ax is not None:
        return ax.figure, ax
    import matplotlib.pyplot as plt

    return plt.subplots(**subplots_kw)


def save_figure(fig, stem: str | Path, *, dpi: int = 110, close: bool = True) -> list[Path]:
    """Write ``stem``.png and ``stem``.svg, cropped to everything drawn (no clipped label or legend); close the
    figure unless ``close=False``. ``dpi`` [1/in] is the PNG's resolution and that of the SVG's rasterized parts
    (large maps, :data:`RASTER_CELLS`); the SVG's other parts are vector.

    The figure's layout (its layout engine, e.g. constrained) and the crop box are computed once, in one draw
    without rendering, and both files are rendered from them: three draws instead of the four of two
    ``savefig(bbox_inches="tight")`` calls, each of which lays the figure out again."""
    stem = Path(stem)
    paths = []
    engine, screen_dpi = fig.get_layout_engine(), fig.dpi
    try:
        stem.parent.mkdir(parents=True, exist_ok=True)
        fig.set_dpi(dpi)  # text extents, hence layout and crop box, at the resolution of the files
        fig.draw_without_rendering()  # the layout engine places the axes, colour bars and legends
        box = fig.get_tightbbox(fig.canvas.get_renderer()).padded(0.08)
        if engine is not None:
            fig.set_layout_engine("none")  # keep that layout for both files
        for ext in ("png", "svg"):
            p = stem.with_name(f"{stem.name}.{ext}")
            fig.savefig(p, dpi=dpi, bbox_inches=box)
            paths.append(p)
    except (IsADirectoryError, NotADirectoryError, PermissionError, FileExistsError) as e:
        raise ConfigError(str(e.filename or stem), f"cannot write the figure there ({e.strerror}); move what is "
                          f"in the way, or write elsewhere") from None
    finally:
        fig.set_dpi(screen_dpi)
        if engine is not None and not close:
            fig.set_layout_engine(engine)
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


def cell_of(c: np.ndarray, value: float) -> int:
    """The index of the cell of centres ``c`` (n,) whose :func:`cell_edges` hold ``value``: the nearest centre,
    the upper cell on a shared edge, and the first or last cell for a value outside the edges."""
    c = np.asarray(c, dtype=float)
    return int(np.clip(np.searchsorted(cell_edges(c), value, side="right") - 1, 0, c.size - 1))


def axis_positions(values) -> tuple[np.ndarray, list[str] | None]:
    """``(positions, tick labels)`` of a coordinate on a figure axis: numbers stay where they are (labels None);
    categories (strings such as ``principal``, ``entries``) are placed at 0, 1, 2, ... and labelled by name."""
    v = np.asarray(values)
    if np.issubdtype(v.dtype, np.number) or v.dtype == bool:
        return v.astype(float), None
    return np.arange(v.size, dtype=float), [str(a) for a in v]


def cell_mesh(ax, x_edges: np.ndarray, y_edges: np.ndarray, values: np.ndarray, **pcolormesh_kw):
    """``ax.pcolormesh`` of the cell values ``values`` (ny, nx) (NaN: not drawn) between the cell boundaries
    ``x_edges`` (nx + 1,) and ``y_edges`` (ny + 1,), rasterized in vector files when the map has more than
    :data:`RASTER_CELLS` cells. Returns the QuadMesh (for a colour bar)."""
    z = np.ma.masked_invalid(np.asarray(values, dtype=float))
    return ax.pcolormesh(x_edges, y_edges, z, shading="flat", rasterized=z.size > RASTER_CELLS, **pcolormesh_kw)


def cell_rectangles(mask: np.ndarray) -> np.ndarray:
    """Cover the True cells of ``mask`` (ny, nx) by disjoint rectangles of cells: ``(k, 4)`` rows ``(row0,
    row1, col0, col1)``, each the cells ``row0 <= j < row1``, ``col0 <= i < col1``. Each row's runs of
    consecutive True cells, joined with the same run of the rows above and below; a region of ``ny`` rows needs
    about as many rectangles as its outline has steps, not as it has cells."""
    m = np.asarray(mask, bool)
    if m.ndim != 2:
        raise ValueError(f"a mask of cells is 2-D (ny, nx), got shape {m.shape}")
    step = np.diff(np.pad(m, ((0, 0), (1, 1))).astype(np.int8), axis=1)
    row, col0 = np.nonzero(step == 1)
    col1 = np.nonzero(step == -1)[1]  # the same rows, in the same order: each run's end after its start
    if row.size == 0:
        return np.zeros((0, 4), np.int64)
    order = np.lexsort((row, col1, col0))  # runs of one extent together, by row
    row, col0, col1 = row[order], col0[order], col1[order]
    starts = np.ones(row.size, bool)  # a run that does not continue the one before it starts a rectangle
    starts[1:] = (col0[1:] != col0[:-1]) | (col1[1:] != col1[:-1]) | (row[1:] != row[:-1] + 1)
    first = np.flatnonzero(starts)
    last = np.append(first[1:], row.size) - 1
    return np.stack([row[first], row[last] + 1, col0[first], col1[first]], axis=1).astype(np.int64)


def draw_cells(ax, x_edges: np.ndarray, y_edges: np.ndarray, mask: np.ndarray, **patch_kw):
    """Draw the True cells of ``mask`` (ny, nx) of a map with cell boundaries ``x_edges`` (nx + 1,) and
    ``y_edges`` (ny + 1,) as one patch (``matplotlib.patches.PathPatch`` keywords: ``facecolor``, ``hatch``,
    ...) whose outline follows the cell boundaries exactly: a few rectangles (:func:`cell_rectangles`), so
    a vector file stays small at any grid size. Returns the patch, or None when no cell is True."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    rect = cell_rectangles(mask)
    if rect.size == 0:
        return None
    xe, ye = np.asarray(x_edges, float), np.asarray(y_edges, float)
    x0, x1, y0, y1 = xe[rect[:, 2]], xe[rect[:, 3]], ye[rect[:, 0]], ye[rect[:, 1]]
    corners = np.stack([np.stack(c, axis=1) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0))], axis=1)
    codes = np.tile([MplPath.MOVETO, MplPath.LINETO, MplPath.LINETO, MplPath.LINETO, MplPath.CLOSEPOLY], len(rect))
    return ax.add_patch(PathPatch(MplPath(corners.reshape(-1, 2), codes), **patch_kw))


def draw_no_hover(ax, x_edges: np.ndarray, y_edges: np.ndarray, no_hover: np.ndarray):
    """Draw the cells without a hover solution (``no_hover`` (ny, nx), True where none) hatched grey over a
    map with cell boundaries ``x_edges`` (nx + 1,) and ``y_edges`` (ny + 1,) (:func:`draw_cells`). Every map
    draws them this one way; returns the legend handle, or None when every cell hovers."""
    from matplotlib.patches import Patch

    if draw_cells(ax, x_edges, y_edges, no_hover, facecolor="0.88", edgecolor="0.55", linewidth=0.0,
                  hatch="////") is None:
        return None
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


#: Maps of at most this many cells per panel print each cell's value in it.
ANNOTATED_CELLS = 120
#: Numeric axes of at most this many values get one tick per value (at the cell centres).
TICK_EVERY_VALUE = 12


def vehicles_per_cell(ds) -> int | None:
    """The Monte Carlo vehicles of every cell of a sweep's results (``montecarlo.vehicles`` of its resolved config,
    ``config_yaml``); None where the file does not say or a ``grid:`` axis changes it."""
    if "montecarlo.vehicles" in json.loads(ds.attrs.get("grid_json", "{}")):
        return None
    try:
        n = (yaml.safe_load(ds.attrs.get("config_yaml", "")) or {}).get("montecarlo", {}).get("vehicles")
    except (yaml.YAMLError, AttributeError):
        return None
    return int(n) if isinstance(n, int) else None


def _value_label(ds, var: str) -> str:
    """The label of a drawn variable; a count of failed vehicles says of how many."""
    n = vehicles_per_cell(ds) if var == "failures" else None
    return _label(ds, var) + (f", of {n}" if n else "")


def _cell_text(v: float, integer: bool, n: int | None) -> str:
    if not np.isfinite(v):
        return ""
    if integer:
        return f"{v:.0f}/{n}" if n else f"{v:.0f}"
    return f"{v:.3g}"


def annotate_cells(ax, xs: np.ndarray, ys: np.ndarray, values: np.ndarray, mesh, *, of: int | None = None):
    """Print each finite cell value of ``values`` (ny, nx) at its cell centre (``xs`` (nx,), ``ys`` (ny,)) in
    black or white by the brightness of the cell's colour in ``mesh``; whole numbers as ``k`` (``k/of`` with
    ``of``), others with 3 significant digits."""
    z = np.asarray(values, dtype=float)
    finite = z[np.isfinite(z)]
    integer = bool(finite.size) and bool(np.all(finite == np.round(finite)))
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            text = _cell_text(z[j, i], integer, of)
            if text:
                r, g, b, _ = mesh.cmap(mesh.norm(z[j, i]))
                dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5
                ax.text(x, y, text, ha="center", va="center", fontsize=8, color="white" if dark else "black")


def _coord_text(d: str, v) -> str:
    return f"{d} = {v:g}" if np.issubdtype(np.asarray(v).dtype, np.number) else f"{d} = {v}"


def _title(ds, var: str, note: str) -> str:
    head = _value_label(ds, var)
    title = ds.attrs.get("title")
    return (f"{title}: {head}" if title else head) + (f"\n({note})" if note else "")


def heatmap(ds, var: str, *, x: str, y: str, facet: str | None = None, ax=None):
    """``ds[var]`` over the dims ``x`` and ``y`` of an N-D results Dataset, one panel per value of ``facet``
    (other dims at their first value, named in the title). Categorical dims (strings) get one labelled column
    or row per value; counts and fractions start their colour scale at 0 (negative counts, no Monte Carlo, are
    missing); where the Dataset has ``hover_ok`` on the same dims, cells without hover are drawn by
    :func:`draw_no_hover`. Maps of at most :data:`ANNOTATED_CELLS` cells print every value in its cell (a count
    of failed vehicles as ``failures/vehicles``); a numeric axis of at most :data:`TICK_EVERY_VALUE` values has a
    tick at every value. Returns the Figure."""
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
        fig, grid_axes = plt.subplots(1, len(facets), figsize=(4.6 * len(facets) + 1.2, 4.4), squeeze=False,
                                      constrained_layout=True)
        axes = list(grid_axes[0])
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
    if xticks is None and xs.size <= TICK_EVERY_VALUE:
        xticks = [f"{v:g}" for v in xs]
    if yticks is None and ys.size <= TICK_EVERY_VALUE:
        yticks = [f"{v:g}" for v in ys]
    annotate = xs.size * ys.size <= ANNOTATED_CELLS
    of = vehicles_per_cell(ds) if var == "failures" else None
    mesh = None
    handles: list = []
    for a, i in zip(axes, facets):
        sel = _selector(facet, i)
        z = _values(ds, sel(da).transpose(y, x), var)
        mesh = cell_mesh(a, xe, ye, z, vmin=lo, vmax=hi if hi > lo else lo + 1,
                         cmap="magma_r" if "fail" in var else "viridis")
        if annotate:
            annotate_cells(a, xs, ys, z, mesh, of=of)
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
        if facet is not None and i is not None:
            a.set_title(_coord_text(facet, ds[facet].values[i]), fontsize=9)
    assert mesh is not None  # one facet at least
    cb = fig.colorbar(mesh, ax=axes, shrink=0.9)
    cb.set_label(_value_label(ds, var))
    if handles:
        legend_outside(axes[0], handles)
    fig.suptitle(_title(ds, var, note), fontsize=10)
    return fig


def _selector(dim: str | None, i: int | None) -> Callable[[Any], Any]:
    """Selects position ``i`` of ``dim`` from a DataArray (the identity when either is None)."""
    if dim is None or i is None:
        return lambda t: t
    return lambda t: t.isel({dim: i})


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
        sel = _selector(other, i)
        label = None if i is None or other is None else _coord_text(other, ds[other].values[i])
        (line,) = ax.plot(xs, _values(ds, sel(da), var), marker="o", ms=3, label=label)
        if lo_hi is not None:
            ax.fill_between(xs, np.asarray(sel(lo_hi[0]).values, float), np.asarray(sel(lo_hi[1]).values, float),
                            color=line.get_color(), alpha=0.2, lw=0, label="95 % interval" if i in (None, 0) else None)
    if xticks is not None:
        ax.set_xticks(xs, xticks)
    if _is_count(ds, var):
        ax.set_ylim(bottom=0.0)
    ax.set_xlabel(_label(ds, x))
    ax.set_ylabel(_value_label(ds, var))
    ax.grid(alpha=0.3)
    if other or lo_hi is not None:
        legend_outside(ax, ncol=2)
    ax.set_title(_title(ds, var, note), fontsize=9)
    return fig
