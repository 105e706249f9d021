"""Maps of the Monospinner design study (Figs. 6 and 7 of the paper) and time histories (Figs. 8-9 style).

Every function returns a matplotlib Figure (drawn into ``ax`` when one is given) and leaves the backend alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..binomial import clopper_pearson
from ..plots import cell_edges, cell_mesh, cell_of, draw_cells, draw_no_hover, legend_outside, new_figure, save_figure

__all__ = ["plot_results", "saturation_map", "failure_map", "interval_width_map", "failure_interval", "chosen_cell",
           "plot_time_history"]


def chosen_cell(ds) -> dict | None:
    """The grid cell that contains the chosen design (``chosen_x``, ``chosen_y`` attributes, m): its centre and
    indices, or None when no design is chosen or it lies outside the grid. Reported numbers belong to this cell."""
    cx, cy = float(ds.attrs.get("chosen_x", np.nan)), float(ds.attrs.get("chosen_y", np.nan))
    if not (np.isfinite(cx) and np.isfinite(cy)):
        return None
    x, y = ds["x"].values, ds["y"].values
    xe, ye = cell_edges(x), cell_edges(y)
    if not (xe[0] <= cx <= xe[-1] and ye[0] <= cy <= ye[-1]):
        return None
    i, j = cell_of(x, cx), cell_of(y, cy)
    return {"chosen": (cx, cy), "x": float(x[i]), "y": float(y[j]), "ix": i, "iy": j}


def _noise_label(ds) -> str:
    try:
        meas = json.loads(ds.attrs.get("noise_measurement_std", "[]"))
    except (TypeError, ValueError):
        meas = []
    act = float(ds.attrs.get("noise_actuator_std", np.nan))
    if len(meas) == 9:
        return (f"noise std: position {meas[0]:g} m, attitude {meas[3]:g} rad, body rates {meas[5]:g} rad/s, "
                f"thrust {meas[8]:g} N; actuator {act:g} N")
    return ""


def _subtitle(ds) -> str:
    rate = ds.attrs.get("control_rate_hz", "?")
    res = float(np.diff(ds["x"].values[:2])[0]) if ds["x"].size > 1 else float("nan")
    return f"{_noise_label(ds)}\ncontrol {float(rate):g} Hz; grid {res:g} m"


def _decorate(ax, ds, hover, extra_masks=()):
    """No-hover cells by :func:`mcdesign.plots.draw_no_hover`, further masks ``(mask, colour, label)`` drawn
    flat (:func:`mcdesign.plots.draw_cells`), the chosen cell marked, axes labelled in the design frame, the
    legend below the map."""
    from matplotlib.patches import Patch, Rectangle

    x, y = ds["x"].values, ds["y"].values
    xe, ye = cell_edges(x), cell_edges(y)
    handles = [h for h in [draw_no_hover(ax, xe, ye, ~hover)] if h is not None]
    for mask, colour, label in extra_masks:
        if draw_cells(ax, xe, ye, mask, facecolor=colour, linewidth=0.0) is not None:
            handles.append(Patch(facecolor=colour, edgecolor="0.3", label=label))
    cell = chosen_cell(ds)
    if cell is not None:
        (cx, cy), i, j = cell["chosen"], cell["ix"], cell["iy"]
        ax.add_patch(Rectangle(
            (xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], fill=False, ec="red", lw=1.6))
        (h,) = ax.plot(cx, cy, marker="*", ms=15, mfc="red", mec="white", mew=1.2, ls="none",
                       label=f"chosen design ({cx:.3f}, {cy:.3f}) m in cell ({cell['x']:.3f}, {cell['y']:.3f})")
        handles.append(h)
    ax.set_xlabel(f"{ds['x'].attrs.get('long_name', 'x')} [m]")
    ax.set_ylabel(f"{ds['y'].attrs.get('long_name', 'y')} [m]")
    ax.set_aspect("equal")
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    if handles:
        legend_outside(ax, handles)


def saturation_map(ds, ax=None):
    """Fig. 6: the closed-form probability of input saturation per control step, eqs. (46)-(54), over the
    design grid (log colour scale; the colour bar is labelled in probabilities at any range). Returns the Figure."""
    from matplotlib import colors, ticker

    fig, ax = new_figure(ax, figsize=(7.2, 6.2), constrained_layout=True)
    hover = np.asarray(ds["hover_ok"].values, bool)
    z = np.where(hover, np.asarray(ds["log10_p_sat"].values, float), np.nan)
    fin = z[np.isfinite(z)]
    lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (-10.0, 0.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    m = cell_mesh(ax, cell_edges(ds["x"].values), cell_edges(ds["y"].values), z, cmap="viridis",
                  norm=colors.Normalize(lo, hi))
    cb = fig.colorbar(m, ax=ax, shrink=0.9)
    cb.set_label("P(f_bar + u_true > f_max) per control step")
    if hi - lo >= 2:  # whole decades
        cb.locator = ticker.MaxNLocator(nbins=10, integer=True)
        cb.formatter = ticker.FuncFormatter(lambda v, _: f"$10^{{{int(round(v))}}}$")
    else:  # a narrow range: probabilities at nice log positions
        cb.locator = ticker.MaxNLocator(nbins=6)
        cb.formatter = ticker.FuncFormatter(lambda v, _: f"{10.0 ** v:.2g}")
    cb.update_ticks()
    _decorate(ax, ds, hover)
    title = "Probability of input saturation per control step (Fig. 6)"
    cell = chosen_cell(ds)
    if cell is not None:
        v = z[cell["iy"], cell["ix"]]
        title += f"\nchosen cell: P = {10.0 ** v:.3g}" if np.isfinite(v) else "\nchosen cell: no hover"
    ax.set_title(f"{title}\n{_subtitle(ds)}", fontsize=9)
    return fig


def failure_map(ds, ax=None):
    """Fig. 7: Monte Carlo failures (final distance above the failure distance, Section 5.2.2) per cell, as
    integer counts; cells without a Monte Carlo (no controllable hover) are drawn apart. Returns the Figure."""
    import matplotlib
    from matplotlib import colors, ticker

    fig, ax = new_figure(ax, figsize=(7.2, 6.2), constrained_layout=True)
    mc = json.loads(ds.attrs.get("montecarlo", "{}"))
    nveh = int(mc.get("vehicles", int(np.nanmax(ds["failures"].values)) if ds["failures"].size else 1))
    hover = np.asarray(ds["hover_ok"].values, bool)
    f = np.asarray(ds["failures"].values)
    skipped = hover & ~(f >= 0)  # no count (a missing value)
    z = np.where(hover & (f >= 0), f.astype(float), np.nan)
    levels = np.arange(-0.5, nveh + 1.0, max(1, int(np.ceil((nveh + 1) / 64))))  # integer bins
    cmap = matplotlib.colormaps["magma_r"]
    norm = colors.BoundaryNorm(levels, cmap.N)
    m = cell_mesh(ax, cell_edges(ds["x"].values), cell_edges(ds["y"].values), z, cmap=cmap, norm=norm)
    ticks = [t for t in ticker.MaxNLocator(nbins=8, integer=True).tick_values(0, nveh) if 0 <= t <= nveh]
    cb = fig.colorbar(m, ax=ax, shrink=0.9, ticks=ticks)
    cb.set_label(f"failures of {nveh} vehicles (final distance > {mc.get('failure_distance', 5.0):g} m)")
    _decorate(ax, ds, hover, [(skipped, "#7fb3d5", "no Monte Carlo (linear model not controllable)")])
    title = f"Monte Carlo failures of {nveh} perturbed vehicles (Fig. 7)"
    cell = chosen_cell(ds)
    if cell is not None:
        v = f[cell["iy"], cell["ix"]]
        title += f"\nchosen cell ({cell['x']:.3f}, {cell['y']:.3f}) m: " + (f"{int(v)} of {nveh} failed" if v >= 0
                                                                            else "no Monte Carlo")
    ax.set_title(f"{title}\n{_subtitle(ds)}", fontsize=9)
    return fig


def failure_interval(ds) -> tuple[np.ndarray, np.ndarray]:
    """The 95 % Clopper-Pearson interval ``(lower, upper)`` of each cell's failure fraction (Section 5.2.2):
    the ``failure_fraction_lower``/``_upper`` variables, or computed from ``failures`` and the number of vehicles
    (the ``montecarlo`` attribute) for results without them; NaN where no Monte Carlo ran."""
    if "failure_fraction_lower" in ds and "failure_fraction_upper" in ds:
        return np.asarray(ds["failure_fraction_lower"].values), np.asarray(ds["failure_fraction_upper"].values)
    nveh = int(json.loads(ds.attrs.get("montecarlo", "{}")).get("vehicles", 0))
    return clopper_pearson(np.asarray(ds["failures"].values), nveh)


def interval_width_map(ds, ax=None):
    """The width ``upper - lower`` of the 95 % Clopper-Pearson interval of each cell's Monte Carlo failure
    fraction (how far the Fig. 7 counts pin down the failure probability), over the design grid; cells without
    a Monte Carlo are drawn apart. Returns the Figure."""
    fig, ax = new_figure(ax, figsize=(7.2, 6.2), constrained_layout=True)
    lower, upper = failure_interval(ds)
    hover = np.asarray(ds["hover_ok"].values, bool)
    width = np.where(hover, upper - lower, np.nan)
    skipped = hover & ~np.isfinite(width)
    m = cell_mesh(ax, cell_edges(ds["x"].values), cell_edges(ds["y"].values), width, cmap="cividis", vmin=0.0,
                  vmax=float(np.nanmax(width)) if np.isfinite(width).any() else 1.0)
    cb = fig.colorbar(m, ax=ax, shrink=0.9)
    cb.set_label("width of the 95 % Clopper-Pearson interval of the failure fraction")
    _decorate(ax, ds, hover, [(skipped, "#7fb3d5", "no Monte Carlo (linear model not controllable)")])
    mc = json.loads(ds.attrs.get("montecarlo", "{}"))
    title = f"Uncertainty of the Monte Carlo failure fraction ({mc.get('vehicles', '?')} vehicles per cell)"
    cell = chosen_cell(ds)
    if cell is not None:
        lo, hi = lower[cell["iy"], cell["ix"]], upper[cell["iy"], cell["ix"]]
        title += f"\nchosen cell: [{lo:.3f}, {hi:.3f}]" if np.isfinite(lo) else "\nchosen cell: no Monte Carlo"
    ax.set_title(f"{title}\n{_subtitle(ds)}", fontsize=9)
    return fig


def plot_results(ds, out_dir: Path) -> list[Path]:
    """Write every map that the sweep results ``ds`` support into ``out_dir``: ``fig6_saturation`` and
    ``fig7_montecarlo`` (PNG + SVG)."""
    out_dir = Path(out_dir)
    made = []
    if "log10_p_sat" in ds:
        made += save_figure(saturation_map(ds), out_dir / "fig6_saturation", dpi=150)
    if "failures" in ds:
        made += save_figure(failure_map(ds), out_dir / "fig7_montecarlo", dpi=150)
    return made


def plot_time_history(t, series: dict, title: str):
    """Stacked time histories (Figs. 8-9 style) against ``t`` (s): ``series`` maps a panel label (with its unit)
    to ``{line label: values}``. A line's values are an array ``(n_t,)``, or ``(k, n_t)`` for ``k`` lines
    sharing one legend entry; or a dict ``{"values": array, **matplotlib line keywords}`` (colour, width...).
    Returns the Figure."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(series), 1, figsize=(8, 2.2 * len(series)), sharex=True, constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, (label, lines) in zip(axes, series.items()):
        for name, v in lines.items():
            kw = {"lw": 1.0}
            if isinstance(v, dict):
                kw.update({k: a for k, a in v.items() if k != "values"})
                v = v["values"]
            v = np.asarray(v)
            for i, row in enumerate(np.atleast_2d(v)):
                ax.plot(t, row, label=name if i == 0 else "_nolegend_", **kw)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=min(4, len(lines)))
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title, fontsize=10)
    return fig
