"""Heatmaps of sweep results (Figs. 6 and 7 of the Monospinner paper) and time histories (Fig. 8 style)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..plots import cell_edges, new_figure, save_figure

__all__ = ["plot_results", "heatmap", "plot_time_history"]


def heatmap(ds, var: str, *, title: str, cbar_label: str, log10_values: bool = False, vmin=None, vmax=None,
            cmap="viridis", ax=None):
    """One heatmap of ``ds[var]`` over (x, y) (m): hatched cells without hover, the chosen design marked.
    Returns the Figure (drawn into ``ax`` when given).

    ``log10_values``: the variable already holds log10 of the quantity; the colour bar is labelled in powers
    of ten (a logarithmic colour scale).
    """
    from matplotlib import colors

    x, y = ds["x"].values, ds["y"].values
    z = np.asarray(ds[var].values, dtype=float)
    hover = np.asarray(ds["hover_ok"].values).astype(bool)
    z = np.where(hover, z, np.nan)
    fig, ax = new_figure(ax, figsize=(7.0, 6.0), constrained_layout=True)
    xe, ye = cell_edges(x), cell_edges(y)
    finite = z[np.isfinite(z)]
    if finite.size:
        lo = np.nanmin(finite) if vmin is None else vmin
        hi = np.nanmax(finite) if vmax is None else vmax
        if hi <= lo:
            hi = lo + 1.0
    else:
        lo, hi = 0.0, 1.0
    m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(z), cmap=cmap, norm=colors.Normalize(lo, hi), shading="flat")
    cb = fig.colorbar(m, ax=ax, shrink=0.9)
    cb.set_label(cbar_label)
    if log10_values:
        ticks = np.arange(np.ceil(lo), np.floor(hi) + 1)
        if ticks.size > 12:
            ticks = ticks[:: int(np.ceil(ticks.size / 10))]
        if ticks.size:
            cb.set_ticks(ticks)
            cb.set_ticklabels([f"$10^{{{int(t)}}}$" for t in ticks])
    no = (~hover).astype(float)
    if no.any():
        # exact cells in light grey, hatching over them (contour-interpolated at the cell scale)
        ax.pcolormesh(xe, ye, np.ma.masked_where(hover, no), cmap=colors.ListedColormap(["0.88"]), shading="flat")
        if no.shape[0] > 1 and no.shape[1] > 1:
            ax.contourf(x, y, no, levels=[0.5, 1.5], colors="none", hatches=["////"])
        ax.fill_between([], [], facecolor="0.88", hatch="////", edgecolor="0.3", label="no hover solution")
    cx, cy = float(ds.attrs.get("chosen_x", np.nan)), float(ds.attrs.get("chosen_y", np.nan))
    if np.isfinite(cx):
        ax.plot(cx, cy, marker="*", ms=16, mfc="red", mec="white", mew=1.2, ls="none",
                label=f"chosen design ({cx:.2f}, {cy:.2f}) m")
    ax.set_xlabel("electronics x in the design frame [m]")
    ax.set_ylabel("electronics y in the design frame [m]")
    ax.set_aspect("equal")
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower left", fontsize=8, framealpha=0.85)
    return fig


def _noise_label(ds) -> str:
    try:
        meas = json.loads(ds.attrs.get("noise_measurement_std", "[]"))
    except (TypeError, ValueError):
        meas = []
    act = ds.attrs.get("noise_actuator_std", np.nan)
    if meas:
        return f"noise: meas. std {meas[0]:g} m/rad, {meas[5]:g} rad/s, N; act. std {float(act):g} N"
    return ""


def plot_results(ds, out_dir: Path) -> list[Path]:
    """Write every heatmap that the sweep results ``ds`` support into ``out_dir`` (Figs. 6 and 7)."""
    out_dir = Path(out_dir)
    rate = ds.attrs.get("control_rate_hz", "?")
    noise = _noise_label(ds)
    res = float(np.diff(ds["x"].values[:2])[0]) if ds["x"].size > 1 else float("nan")
    made = []
    if "log10_p_sat" in ds:
        fig = heatmap(ds, "log10_p_sat", title=f"Probability of input saturation per control step (Fig. 6)\n{noise}; "
                      f"{rate} Hz; grid {res:g} m", cbar_label="P(f_bar + u_true > max thrust)", log10_values=True,
                      cmap="viridis")
        made += save_figure(fig, out_dir / "fig6_saturation", dpi=150)
    if "failures" in ds:
        nveh = json.loads(ds.attrs.get("montecarlo", "{}")).get("vehicles", None)
        fig = heatmap(ds, "failures", title=f"Monte Carlo failures of {nveh} perturbed vehicles (Fig. 7)\n{noise}; "
                      f"{rate} Hz; grid {res:g} m", cbar_label=f"failures (final distance > 5 m) of {nveh}",
                      vmin=0, vmax=nveh, cmap="magma_r")
        made += save_figure(fig, out_dir / "fig7_montecarlo", dpi=150)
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
