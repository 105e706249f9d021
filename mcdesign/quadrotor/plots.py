"""Figures of the quadrotor thrust-direction study (Fritsch, "Fast Tracking Control for the Thrust Direction of a
Quadrotor Helicopter"): set point, tracking, error identity, random-start Monte Carlo, and the sweep heatmaps.

Every function takes plain numpy data (recorded trajectories: ``t`` in s, ``phi`` in rad, torques in N m,
directions in inertial north-east-down coordinates), writes ``STEM.png`` and ``STEM.svg`` with
:func:`mcdesign.plots.save_figure` and returns their paths. Matplotlib is imported inside the functions only.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..plots import new_figure, save_figure

if TYPE_CHECKING:
    from .controller import ThrustDirectionGains

__all__ = ["plot_setpoint", "plot_tracking", "plot_identity", "plot_montecarlo", "plot_sweep"]


def plot_setpoint(tr: dict, V: np.ndarray, gains: ThrustDirectionGains, curve: tuple, tol_deg: float,
                  stem: Path) -> list[Path]:
    """The set-point run: phi, V (15), torques against the bounds (12), and the phase plane with the switching
    curve (37) (``curve = (phi grid, s_phi)``, rad and rad/s); ``gains`` the controller's numbers."""
    t = tr["t"]
    fig, ax = new_figure(nrows=2, ncols=2, figsize=(10, 7))
    ax[0, 0].semilogy(t, np.degrees(tr["phi"]))
    ax[0, 0].axhline(tol_deg, color="k", ls=":", lw=0.8)
    ax[0, 0].set(xlabel="t [s]", ylabel="phi [deg]", title="set point: alignment error")
    ax[0, 1].plot(t, V)
    ax[0, 1].set(xlabel="t [s]", ylabel="V [J]", title="energy V (15) (non-increasing)")
    ax[1, 0].plot(t, np.linalg.norm(tr["tau_tilde"][:, :2], axis=1), label="|tau~_xy|")
    ax[1, 0].plot(t, np.abs(tr["tau_tilde"][:, 2]), label="|tau~_z|")
    ax[1, 0].axhline(float(gains.tau_xy), color="C0", ls=":", lw=0.8)
    ax[1, 0].axhline(float(gains.tau_z), color="C1", ls=":", lw=0.8)
    ax[1, 0].set(xlabel="t [s]", ylabel="torque [N m]", title="torques and bounds (12)")
    ax[1, 0].legend()
    # phase plane: phi_dot = -e_phi . omega~_xy (21)
    wt, zdB = tr["wt"], tr["zdB"]
    s = np.linalg.norm(zdB[:, :2], axis=1)
    e_phi = np.stack([-zdB[:, 1], zdB[:, 0]], 1) / np.maximum(s, 1e-300)[:, None]
    phidot = -(e_phi * wt[:, :2]).sum(1)
    grid, sw = curve
    a = ax[1, 1]
    a.plot(np.degrees(tr["phi"]), phidot, label="trajectory")
    a.plot(np.degrees(grid), sw, "k--", lw=0.8, label="s_phi (37)")
    a.plot(np.degrees(grid), float(gains.r_phi) * sw, "k:", lw=0.8, label="r_phi s_phi")
    pl, pu, dp = (float(getattr(gains, k)) for k in ("phi_l", "phi_u", "dphi"))
    for v in (pl, pl + dp, pu - dp, pu):
        a.axvline(np.degrees(v), color="0.7", lw=0.5)
    a.set(xlabel="phi [deg]", ylabel="phi_dot [rad/s]", title="phase plane (cf. Fig. 2)")
    a.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, stem)


def plot_tracking(runs: dict, tol_deg: float, stem: Path) -> list[Path]:
    """Per moving reference (``runs[name] = (trajectory, z_d samples (n, 3))``): the desired and the body z
    direction on the horizontal plane, the tracking error, and the applied torque (10) against tau_tilde."""
    fig, ax = new_figure(nrows=len(runs), ncols=3, figsize=(13, 3.5 * len(runs)), squeeze=False)
    for j, (name, (tr, zd)) in enumerate(runs.items()):
        t = tr["t"]
        a = ax[j, 0]
        a.plot(zd[:, 0], zd[:, 1], "k--", lw=1, label="z_d")
        a.plot(tr["z_I"][:, 0], tr["z_I"][:, 1], lw=1, label="body z")
        a.set(aspect="equal", xlabel="north component [-]", ylabel="east component [-]",
              title=f"{name}: directions on the horizontal plane")
        a.legend(fontsize=8)
        ax[j, 1].semilogy(t, np.degrees(np.maximum(tr["phi"], 1e-12)))
        ax[j, 1].axhline(tol_deg, color="k", ls=":", lw=0.8)
        ax[j, 1].set(xlabel="t [s]", ylabel="phi [deg]", title=f"{name}: tracking error")
        ax[j, 2].plot(t, np.linalg.norm(tr["tau"][:, :2], axis=1), label="|tau_xy| applied (10)")
        ax[j, 2].plot(t, np.linalg.norm(tr["tau_tilde"][:, :2], axis=1), "--", label="|tau~_xy| (bounded)")
        ax[j, 2].set(xlabel="t [s]", ylabel="N m", title=f"{name}: torques")
        ax[j, 2].legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, stem)


def plot_identity(ident: dict, loop: str, stem: Path) -> list[Path]:
    """The same initial error under every reference (``ident[name]`` a trajectory, ``"setpoint"`` among them):
    phi, and the largest difference of the error state from the set-point run."""
    fig, ax = new_figure(ncols=2, figsize=(11, 4))
    t = ident["setpoint"]["t"]
    for name, ls in zip(ident, ("-", "--", ":", "-.")):
        ax[0].plot(t, np.degrees(ident[name]["phi"]), ls, label=name)
    ax[0].set(xlabel="t [s]", ylabel="phi [deg]", title=f"same initial error, {len(ident)} references")
    ax[0].legend()
    base = ident["setpoint"]
    for name in (n for n in ident if n != "setpoint"):
        d = np.max(np.abs(np.concatenate([ident[name]["zdB"] - base["zdB"], ident[name]["wt"] - base["wt"]], 1)), 1)
        ax[1].semilogy(t, np.maximum(d, 1e-18), label=f"{name} - setpoint")
    ax[1].set(xlabel="t [s]", ylabel="max |difference| of (z_dB, omega~)", title=f"error-state difference ({loop})")
    ax[1].legend()
    fig.tight_layout()
    return save_figure(fig, stem)


def plot_montecarlo(t: np.ndarray, phi: np.ndarray, V: np.ndarray, settle: np.ndarray, failed: np.ndarray,
                    tol_deg: float, stem: Path, n_shown: int = 100) -> list[Path]:
    """Random starts (``phi``, ``V`` of shape (n, n_rec) at the times ``t``): phi, the convergence times of the
    vehicles that did not fail, and V normalized by its initial value."""
    n = phi.shape[0]
    fig, ax = new_figure(ncols=3, figsize=(14, 4))
    for i in range(min(n_shown, n)):
        ax[0].semilogy(t, np.degrees(np.maximum(phi[i], 1e-12)), lw=0.5, color="C0", alpha=0.5)
    ax[0].axhline(tol_deg, color="k", ls=":", lw=0.8)
    ax[0].set(xlabel="t [s]", ylabel="phi [deg]", ylim=(1e-4, 200),
              title=f"{n} random starts ({min(n_shown, n)} shown)")
    ax[1].hist(settle[~failed], bins=40)
    ax[1].set(xlabel=f"convergence time (phi < {tol_deg:g} deg) [s]", ylabel="count",
              title=f"failed: {int(failed.sum())} of {n}")
    for i in range(min(n_shown, V.shape[0])):
        ax[2].plot(t, V[i] / V[i, 0], lw=0.5, color="C1", alpha=0.5)
    ax[2].set(xlabel="t [s]", ylabel="V / V(0)", title="energy V (15), normalized")
    fig.tight_layout()
    return save_figure(fig, stem)


def plot_sweep(ds, out: Path) -> list[Path]:
    """Heatmaps of a sweep's results (``OUT/<out_name>.{png,svg}``): every convergence-time percentile
    (failed vehicles count as +inf) and the failure fraction, over the two swept parameters."""
    xn, yn = ds["failure_fraction"].dims
    pct = ds["percentile"].values
    panels = [(f"convergence time p{p:g} [s]", ds["settle_time_percentile"].sel(percentile=p).values) for p in pct]
    panels.append(("failure fraction", ds["failure_fraction"].values))
    fig, ax = new_figure(ncols=len(panels), figsize=(4.6 * len(panels), 3.8), squeeze=False)
    xv, yv = ds[xn].values, ds[yn].values
    label = lambda name: f"{name} [{ds[name].attrs['units']}]" if "units" in ds[name].attrs else name  # noqa: E731
    for a, (title, val) in zip(ax[0], panels):
        v = np.where(np.isfinite(val), val, np.nan)
        frac = "fraction" in title
        im = a.imshow(v.T, origin="lower", aspect="auto", cmap="magma_r" if frac else "viridis",
                      vmin=0 if frac else None, vmax=1 if frac else None)
        a.set_xticks(range(len(xv)), [f"{x:g}" for x in xv], rotation=45)
        a.set_yticks(range(len(yv)), [f"{y:g}" for y in yv])
        a.set(xlabel=label(xn), ylabel=label(yn), title=title)
        for i in range(len(xv)):
            for j in range(len(yv)):
                fin = np.isfinite(val[i, j])
                color = ("k" if frac else "w") if fin else "r"
                a.text(i, j, f"{val[i, j]:.2f}" if fin else "fail", ha="center", va="center", fontsize=7,
                       color=color)
        fig.colorbar(im, ax=a)
    fig.suptitle(f"{ds.sizes['vehicle']} vehicles per cell, inertia mismatch +-{ds.attrs['inertia_rel']:g}, "
                 f"loop {ds.attrs['loop']}", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, Path(out) / ds.attrs.get("out_name", "quadrotor_sweep"))
