"""Figures of the hexarotor study: the three-phase time histories (Fig. 4 style), the nine initial attitudes
(Fig. 5 style) and the tilt-sweep heatmaps. Matplotlib is imported inside the functions only; every function
writes ``STEM.png`` and ``STEM.svg`` and returns their paths."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from mcdesign.plots import new_figure, save_figure
from mcdesign.rotations import quat_conjugate, quat_multiply, rpy_from_quat

from .plant import quat_angle, rotor_rates_hz

__all__ = ["plot_three_phase", "plot_fig5", "plot_sweep", "SWEEP_FIGURE"]

SWEEP_FIGURE = "hexarotor_tilt_heatmaps"
CLAIMED_RANGE_HZ = (60.0, 110.0)  # Section 7: "all the spinning rates belong to [60, 110] Hz"
DPI = 90


def _q_inv_mul(a, b) -> np.ndarray:
    return np.asarray(quat_multiply(quat_conjugate(jnp.asarray(a)), jnp.asarray(b)))


def _rate_panel(ax, t, tr, i=None, lw=0.8, colors=None):
    """Applied rotor-rate commands (solid) and, where they differ, the commanded ``sqrt(u)`` (dotted)."""
    applied = tr["rate_hz"] if i is None else tr["rate_hz"][i]
    commanded = rotor_rates_hz(tr["u"] if i is None else tr["u"][i])
    lines = ax.plot(t, applied, lw=lw)
    if colors is not None:
        for ln, c in zip(lines, colors):
            ln.set_color(c)
    if tr.get("rate_limits_hz") is not None:
        for ln, k in zip(lines, range(applied.shape[1])):
            if np.max(np.abs(commanded[:, k] - applied[:, k])) > 0.5:
                ax.plot(t, commanded[:, k], ls=":", lw=0.6, color=ln.get_color())
        for lim in tr["rate_limits_hz"]:
            ax.axhline(lim, color="k", ls="--", lw=0.6)
    return lines


def plot_three_phase(tr: dict, stem: str | Path, title: str) -> list[Path]:
    """Position, attitude, tracking errors, force and rotor rates of :func:`~mcdesign.hexarotor.study.run_three_phase`.

    Rows: ``p`` and its reference (m), roll/pitch/yaw and their reference (deg), the roll/pitch/yaw of
    ``q_Delta = q_d^-1 o q`` (28) (deg), ``omega_Delta = omega - omega_d`` (rad/s), ``e_p`` (m), ``e_v`` (m/s),
    ``f`` with ``m g`` (N), rotor rates (Hz: the applied, clipped and quantized commands, solid; in the realistic
    mode also ``sqrt(u)`` where it differs, dotted, and the quantization levels' range, dashed).
    """
    t = tr["t"]
    ph = tr["phases"]
    tb = np.asarray([p[0] for p in ph])
    idx = [int(np.sum(tt >= tb - 1e-9) - 1) for tt in t]
    pr = np.stack([np.asarray(ph[i][1]) for i in idx])
    qr = np.stack([np.asarray(ph[i][3]) for i in idx])
    rpy = np.degrees(np.asarray(rpy_from_quat(jnp.asarray(tr["q"]))))
    qref = np.where((t >= tb[-1])[:, None], qr, tr["q_d"])  # q_r = q_d in phases 1-2 (as in the paper)
    rpy_r = np.degrees(np.asarray(rpy_from_quat(jnp.asarray(qref))))
    rpyD = np.degrees(np.asarray(rpy_from_quat(jnp.asarray(_q_inv_mul(tr["q_d"], tr["q"])))))
    wD = tr["w"] - tr["omega_d"]
    ep = tr["p"] - pr
    fig, axs = new_figure(None, nrows=8, ncols=1, figsize=(7, 13), sharex=True)
    xyz, angles = ["x", "y", "z"], ["roll", "pitch", "yaw"]
    for k in range(3):
        axs[0].plot(t, tr["p"][:, k], label=xyz[k])
        axs[0].plot(t, pr[:, k], "k--", lw=0.7)
        axs[1].plot(t, rpy[:, k], label=angles[k])
        axs[1].plot(t, rpy_r[:, k], "k--", lw=0.7)
        axs[2].plot(t, rpyD[:, k], label=angles[k])
        axs[3].plot(t, wD[:, k], label=xyz[k])
        axs[4].plot(t, ep[:, k], label=xyz[k])
        axs[5].plot(t, tr["v"][:, k], label=xyz[k])
    axs[6].plot(t, tr["f"], label="f")
    axs[6].axhline(tr["mg"], color="k", ls="--", lw=0.7, label="m g")
    lines = _rate_panel(axs[7], t, tr)
    names = ["p [m]", "RPY [deg]", "q_Delta RPY [deg]", "omega_Delta [rad/s]", "e_p [m]", "e_v [m/s]", "f [N]",
             "rotor rate [Hz]"]
    for ax, nm in zip(axs, names):
        ax.set_ylabel(nm, fontsize=8)
        ax.grid(alpha=0.3)
        for tt in tb[1:]:
            ax.axvline(tt, color="gray", lw=0.5)
    axs[7].axhspan(*CLAIMED_RANGE_HZ, color="green", alpha=0.08)
    for ax in axs[:7]:
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    note = "applied" + (" (dotted: sqrt(u) where clipped)" if tr.get("rate_limits_hz") is not None else "")
    axs[7].legend(lines, [f"{i + 1}" for i in range(len(lines))], fontsize=6, ncol=6, loc="lower right",
                  title=f"rotor, {note}", title_fontsize=6)
    axs[-1].set_xlabel("t [s]")
    axs[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, stem, dpi=DPI)


def plot_fig5(tr: dict, stem: str | Path, title: str) -> list[Path]:
    """Angle of ``q_Delta`` (deg), ``|e_p|`` (m), ``f`` (N) and the applied rotor-rate commands (Hz) of the nine
    initial attitudes of :func:`~mcdesign.hexarotor.study.run_fig5` (dashed: the quantization levels' range)."""
    import matplotlib.pyplot as plt

    fig, axs = new_figure(None, nrows=4, ncols=1, figsize=(7, 9), sharex=True)
    cm = plt.get_cmap("tab10")
    for i, (r, p) in enumerate(tr["cases_deg"]):
        t = tr["t"][i]
        ang = np.degrees(quat_angle(_q_inv_mul(tr["q_d"][i], tr["q"][i])))
        e = np.linalg.norm(tr["p"][i] - tr["p_r"], axis=-1)
        c = cm(i % 10)
        axs[0].plot(t, ang, color=c, label=f"({r:+.0f}, {p:+.0f})")
        axs[1].plot(t, e, color=c)
        axs[2].plot(t, tr["f"][i], color=c)
        axs[3].plot(t, tr["rate_hz"][i], color=c, lw=0.5)
    axs[2].axhline(tr["mg"], color="k", ls="--", lw=0.7)
    axs[3].axhspan(*CLAIMED_RANGE_HZ, color="green", alpha=0.08)
    if tr.get("rate_limits_hz") is not None:
        for lim in tr["rate_limits_hz"]:
            axs[3].axhline(lim, color="k", ls="--", lw=0.6)
    for ax, nm in zip(axs, ["angle of q_Delta [deg]", "|e_p| [m]", "f [N]", "applied rotor rates [Hz]"]):
        ax.set_ylabel(nm, fontsize=8)
        ax.grid(alpha=0.3)
    axs[0].legend(title="(roll0, pitch0) deg", fontsize=6, title_fontsize=7, ncol=3)
    axs[-1].set_xlabel("t [s]")
    axs[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, stem, dpi=DPI)


def plot_sweep(ds, out: str | Path) -> list[Path]:
    """The tilt sweep's heatmaps over (``|alpha|``, ``beta``) (deg): failures, saturation, steady rates, position
    error, nominal hover rate; the configured design marked. Writes ``OUT/hexarotor_tilt_heatmaps.{png,svg}``."""
    a, b = ds["alpha"].values, ds["beta"].values
    nv = int(ds.attrs.get("vehicles", ds.sizes.get("vehicle", 0)))
    panels = [("failures", f"failures (of {nv})", "Reds", "{:.0f}"),
              ("saturation_fraction", "saturation: fraction of steps at a rate limit", "Oranges", "{:.2f}"),
              ("worst_steady_rate_hz", "worst (highest) steady rotor rate [Hz]", "viridis", "{:.0f}"),
              ("lowest_steady_rate_hz", "lowest steady rotor rate [Hz]", "viridis", "{:.0f}"),
              ("median_position_error_m", "median final position error [m]", "Purples", "{:.2f}"),
              ("nominal_min_hover_rate_hz", "nominal vehicle: lowest hover rate [Hz] (nan: u < 0)", "viridis",
               "{:.0f}")]
    fig, axs = new_figure(None, nrows=2, ncols=3, figsize=(15, 8))
    a0 = float(ds.attrs.get("design_alpha_deg", np.nan))
    b0 = float(ds.attrs.get("design_beta_deg", np.nan))
    for ax, (var, title, cmap, fmt) in zip(axs.ravel(), panels):
        Z = ds[var].values.astype(float)
        if var == "median_position_error_m":
            Z = np.minimum(Z, 2.0)  # diverged lanes would swamp the colour scale
        im = ax.imshow(Z.T, origin="lower", cmap=cmap, aspect="auto",
                       extent=[-0.5, len(a) - 0.5, -0.5, len(b) - 0.5])
        fig.colorbar(im, ax=ax, shrink=0.85)
        for i in range(len(a)):
            for j in range(len(b)):
                txt = "n/a" if not ds["assumption1"].values[i, j] else fmt.format(Z[i, j])
                rgb = im.cmap(im.norm(Z[i, j]))[:3] if np.isfinite(Z[i, j]) else (1, 1, 1)
                lum = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
                ax.text(i, j, txt, ha="center", va="center", fontsize=7, color="k" if lum > 0.5 else "w")
        ax.set_xticks(range(len(a)), [f"{v:g}" for v in a])
        ax.set_yticks(range(len(b)), [f"{v:g}" for v in b])
        ax.set_xlabel("|alpha| [deg]")
        ax.set_ylabel("beta [deg]")
        ax.set_title(title, fontsize=9)
        ia, ib = np.nonzero(np.isclose(a, a0, atol=1e-3))[0], np.nonzero(np.isclose(b, b0, atol=1e-3))[0]
        if ia.size and ib.size:
            ax.plot(ia[0], ib[0], "s", mfc="none", mec="cyan", ms=18, mew=2)
    realistic = "realistic effects" if int(ds.attrs.get("realistic", 1)) else "ideal"
    fig.suptitle(f"Tilt sweep: {nv} perturbed vehicles per cell, hover tilted "
                 f"{float(ds.attrs.get('tilt_roll_deg', np.nan)):g} deg, {realistic} (cyan: the configured design)",
                 fontsize=10)
    fig.tight_layout()
    return save_figure(fig, Path(out) / SWEEP_FIGURE, dpi=DPI)
