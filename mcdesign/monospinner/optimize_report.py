"""``mcdesign optimize``: run the optimizer of :mod:`mcdesign.monospinner.optimize` on a config, re-evaluate the
best and the reference design exactly (closed form (46)-(54) and a fresh Monte Carlo of Section 5.2.2 on new
seeds), and draw the optimizer paths over a Fig. 6 map (and a Fig. 7-style Monte Carlo map).

The fresh Monte Carlo judges the two designs by their uncertainty (:func:`failure_comparison`): per design the
failures of ``optimize.evaluate.vehicles`` vehicles with their 95 % Clopper-Pearson interval
(:func:`mcdesign.binomial.clopper_pearson`), and Fisher's exact test (two-sided) of equal failure probabilities; the
summary key ``comparison`` holds them.

Outputs in ``OUT``: ``optimize.json`` (the summary), ``optimize_path.npz`` (every trial point: normalized ``u``,
physical ``x``, loss, accepted, terms) and ``optimize_paths.png``/``.svg``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..binomial import clopper_pearson, fisher_exact
from ..engine import vehicle_keys
from ..metrics import to_jsonable
from ..plots import cell_edges, draw_no_hover, legend_outside, save_figure
from ..results import atomic_write_bytes, read_dataset, save_npz
from ..sweeps import RESULT_OVERHEAD, check_limit, check_memory, pad_rows
from .optimize import Compiled, Problem, closed_form, draw_starts, fresh_montecarlo_fn, make_problem, optimize
from .schema import DesignConfig, MonospinnerConfig
from .study import design_cells_fn

__all__ = ["failure_comparison", "run_optimize", "saturation_map", "montecarlo_map", "plot_paths"]


def failure_comparison(failures: dict, vehicles: int, confidence: float = 0.95, alpha: float = 0.05) -> dict:
    """Two designs judged by their Monte Carlo failure counts (Section 5.2.2): ``failures`` maps the two design
    names (``best``, ``reference``) to the number of failed vehicles of ``vehicles`` each.

    Per design: ``failures``, ``failure_fraction`` and its two-sided ``confidence`` Clopper-Pearson interval
    ``interval`` = [lower, upper]. ``test``: Fisher's exact test of the 2 x 2 table (failed, held) x (design),
    two-sided (:func:`mcdesign.binomial.fisher_exact`), its ``p_value``, the sample ``odds_ratio`` and whether the
    difference is significant at ``alpha``; ``verdict`` says which design has fewer failures, or that the test
    does not separate them."""
    names = list(failures)
    if len(names) != 2:
        raise ValueError(f"failure_comparison compares two designs, got {names}")
    n = int(vehicles)
    out = {"vehicles": n, "confidence": confidence, "interval_method": "Clopper-Pearson"}
    for name in names:
        k = int(failures[name])
        lo, hi = clopper_pearson(k, n, confidence)
        out[name] = {"failures": k, "failure_fraction": k / n, "interval": [float(lo), float(hi)]}
    (a, b), (ka, kb) = names, (int(failures[names[0]]), int(failures[names[1]]))
    odds, p = fisher_exact([[ka, n - ka], [kb, n - kb]])
    significant = bool(p < alpha)
    if significant:
        winner = a if ka < kb else b
        verdict = f"{winner} has fewer failures (Fisher exact, two-sided p = {p:.3g} < {alpha:g})"
    else:
        verdict = f"not separated: {ka} vs {kb} failures of {n} (Fisher exact, two-sided p = {p:.3g} >= {alpha:g})"
    out["test"] = {"name": "Fisher exact, two-sided", "p_value": float(p), "odds_ratio": float(odds),
                   "alpha": alpha, "significant": significant, "verdict": verdict}
    return out


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _electronics_axes(prob: Problem, vary: str):
    """Indices of the x and y position variables of the point ``vary`` (or None)."""
    ix = [i for i, v in enumerate(prob.variables) if v.kind == "position" and prob.names[v.point] == vary and v.axis == 0]
    iy = [i for i, v in enumerate(prob.variables) if v.kind == "position" and prob.names[v.point] == vary and v.axis == 1]
    return (ix[0], iy[0]) if ix and iy else None


def saturation_map(prob: Problem, dcfg: DesignConfig, x_slice, resolution: float, chunk: int = 512) -> dict:
    """A Fig. 6 map (log10 P(sat) of (46)-(54)) over the box of ``design:`` every ``resolution`` m, the other
    variables at ``x_slice``, through the sweep's per-cell function (chunked with one compiled size)."""
    xs, ys = dcfg.values_at(resolution)
    X, Y = np.meshgrid(xs, ys)  # cells row-major over (y, x)
    xy_all = np.stack([X.ravel(), Y.ravel()], axis=1)
    n = xy_all.shape[0]
    comp = prob.components_at(jnp.asarray(x_slice, float))
    s = prob.setup
    fn = design_cells_fn(s, dcfg.vary, dcfg.z, jnp.float64, s.noise, components=comp)
    chunk = min(chunk, n)
    parts = []
    for a in range(0, n, chunk):
        xy = pad_rows(xy_all[a:a + chunk], chunk)
        r = _np(fn(jnp.asarray(xy), jnp.full((chunk, 1, 3), np.nan)))
        parts.append({k: v[: min(chunk, n - a)] for k, v in r.items()})
    r = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    ny, nx = X.shape
    lp = np.where(r["hover_ok"] & r["saturation_ok"], r["log10_p_sat"], np.nan)
    return {"x": xs, "y": ys, "log10_p_sat": lp.reshape(ny, nx), "hover_ok": r["hover_ok"].reshape(ny, nx),
            "thrust_fraction": r["thrust_fraction"].reshape(ny, nx), "cells": n}


def montecarlo_map(prob: Problem, comp_mc: Compiled, dcfg: DesignConfig, x_slice, resolution: float, axes) -> dict:
    """A coarse map of the smooth Monte Carlo objective (the optimizer's common random numbers), other variables at
    ``x_slice``; evaluated in batches of 64 designs."""
    xs, ys = dcfg.values_at(resolution)
    X, Y = np.meshgrid(xs, ys)
    pts = np.repeat(np.asarray(x_slice, float)[None], X.size, 0)
    pts[:, axes[0]], pts[:, axes[1]] = X.ravel(), Y.ravel()
    prob_mc = comp_mc.problem
    f = jax.jit(jax.vmap(lambda x: prob_mc.terms(x)))
    out, ok = [], []
    chunk = 64
    for a in range(0, len(pts), chunk):
        blk = pts[a:a + chunk]
        t = _np(f(jnp.asarray(pad_rows(blk, chunk))))
        out.append(t["mc"][: len(blk)])
        ok.append(t["valid"][: len(blk)])
    mcv = np.concatenate(out)
    valid = np.concatenate(ok)
    return {"x": xs, "y": ys, "mc": np.where(valid, mcv, np.nan).reshape(X.shape), "hover_ok": valid.reshape(X.shape)}


def plot_paths(out: Path, panels: list, paths_xy: list, best_xy, chosen_xy, grid_best_xy, title: str) -> list[Path]:
    """Heatmaps (one per panel: dict with x, y, z, label, cmap) with the optimizer paths on top, saved as
    ``out/optimize_paths.png`` and ``.svg``."""
    import matplotlib.pyplot as plt
    from matplotlib import colors

    fig, axes = plt.subplots(1, len(panels), figsize=(6.6 * len(panels), 6.0), constrained_layout=True, squeeze=False)
    for ax, pn in zip(axes[0], panels):
        z = np.asarray(pn["z"], float)
        xe, ye = cell_edges(pn["x"]), cell_edges(pn["y"])
        fin = z[np.isfinite(z)]
        lo, hi = (np.nanmin(fin), np.nanmax(fin)) if fin.size else (0.0, 1.0)
        if pn.get("vmax") is not None:
            hi = pn["vmax"]
        m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(z), cmap=pn.get("cmap", "viridis"),
                          norm=colors.Normalize(lo, hi), shading="flat")
        no_hover = draw_no_hover(ax, xe, ye, ~np.asarray(pn["hover_ok"], bool))
        cb = fig.colorbar(m, ax=ax, shrink=0.85)
        cb.set_label(pn["label"])
        for k, p in enumerate(paths_xy):
            ax.plot(p[:, 0], p[:, 1], "-", color="white", lw=2.2, alpha=0.9)
            ax.plot(p[:, 0], p[:, 1], "-", color="C1", lw=1.1, label="optimizer paths" if k == 0 else None)
            ax.plot(p[0, 0], p[0, 1], "o", ms=5, mfc="C1", mec="k", mew=0.6, label="starts" if k == 0 else None)
        if grid_best_xy is not None and pn.get("grid_best", False):
            ax.plot(*grid_best_xy, marker="s", ms=9, mfc="none", mec="cyan", mew=1.8, ls="none",
                    label=f"best grid cell ({grid_best_xy[0]:.3f}, {grid_best_xy[1]:.3f})")
        if chosen_xy is not None:
            ax.plot(*chosen_xy, marker="*", ms=15, mfc="red", mec="white", mew=1.0, ls="none",
                    label=f"paper's design ({chosen_xy[0]:.2f}, {chosen_xy[1]:.2f})")
        ax.plot(*best_xy, marker="P", ms=13, mfc="yellow", mec="k", mew=1.0, ls="none",
                label=f"optimized ({best_xy[0]:.3f}, {best_xy[1]:.3f})")
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        ax.set_aspect("equal")
        ax.set_xlabel("electronics x in the design frame [m]")
        ax.set_ylabel("electronics y in the design frame [m]")
        ax.set_title(pn["title"], fontsize=9)
        handles, _ = ax.get_legend_handles_labels()
        legend_outside(ax, handles + ([no_hover] if no_hover is not None else []), ncol=2)
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, Path(out) / "optimize_paths", dpi=130)


def _heatmaps(prob: Problem, comp: Compiled, config: MonospinnerConfig, res: dict, x_best, x_ref, names, summary,
              out: Path | None) -> None:
    """The Fig. 6 (and Monte Carlo) maps in the plane of the varied point with the paths; fills ``summary``."""
    ocfg, dcfg = config.optimize, config.design
    assert ocfg is not None and dcfg is not None  # run_optimize draws the maps only with both blocks
    hm = ocfg.heatmap
    axes = _electronics_axes(prob, dcfg.vary)
    if axes is None:
        return
    x_slice = x_best if hm.slice == "best" else x_ref
    th = time.time()
    sat: dict[str, Any]
    if hm.results:
        ds = read_dataset(hm.results)
        sat = {"x": ds["x"].values, "y": ds["y"].values, "log10_p_sat": ds["log10_p_sat"].values,
               "hover_ok": ds["hover_ok"].values.astype(bool), "cells": int(ds["x"].size * ds["y"].size)}
    else:
        sat = saturation_map(prob, dcfg, x_slice, hm.resolution)
    lp = np.where(sat["hover_ok"], sat["log10_p_sat"], np.nan)
    j, i = np.unravel_index(np.nanargmin(lp), lp.shape)
    grid_best = (float(sat["x"][i]), float(sat["y"][j]))
    summary["grid"] = {"resolution": hm.resolution if not hm.results else float(np.diff(sat["x"][:2])[0]),
                       "cells": sat["cells"], "best_cell": grid_best, "best_cell_log10_p_sat": float(lp[j, i]),
                       "slice": hm.slice, "time_s": round(time.time() - th, 2)}
    if out is None:
        return
    panels = [{"x": sat["x"], "y": sat["y"], "z": lp, "hover_ok": sat["hover_ok"], "grid_best": True,
               "label": "log10 P(f_bar + u_true > max thrust)", "cmap": "viridis",
               "title": f"Fig. 6 map, {sat['cells']} cells at {summary['grid']['resolution']:g} m"}]
    if hm.montecarlo_results:
        ds = read_dataset(hm.montecarlo_results)
        nveh = json.loads(ds.attrs.get("montecarlo", "{}")).get("vehicles", "?")
        panels.append({"x": ds["x"].values, "y": ds["y"].values,
                       "z": np.where(ds["hover_ok"].values, ds["failures"].values.astype(float), np.nan),
                       "hover_ok": ds["hover_ok"].values.astype(bool), "cmap": "magma_r",
                       "label": f"failures of {nveh}", "title": "Fig. 7 map (results file)"})
    elif ocfg.effective_weights[1] > 0:
        m = montecarlo_map(prob, comp, dcfg, x_slice, hm.montecarlo_resolution, axes)
        mcc = ocfg.montecarlo
        panels.append({"x": m["x"], "y": m["y"], "z": m["mc"], "hover_ok": m["hover_ok"], "cmap": "magma_r",
                       "label": f"smooth MC objective ({mcc.measure})",
                       "title": f"Fig. 7-style map of the optimizer's MC objective: {mcc.vehicles} vehicles, "
                                f"{mcc.duration_s:g} s, {m['x'].size * m['y'].size} cells at "
                                f"{hm.montecarlo_resolution:g} m"})
    X = np.asarray(prob.to_x(jnp.asarray(res["u"])))
    paths = [X[:, k][:, list(axes)] for k in range(X.shape[1])]
    chosen = tuple(dcfg.chosen) if dcfg.chosen is not None else None
    others = [n for i, n in enumerate(names) if i not in axes]
    slice_note = f"; other variables ({', '.join(others)}) at the {hm.slice} design's values" if others else ""
    figs = plot_paths(out, panels, paths, (x_best[axes[0]], x_best[axes[1]]), chosen, grid_best,
                      f"{ocfg.objective} objective: {ocfg.starts} Adam starts x {ocfg.iterations} "
                      f"iterations = {res['evaluations']} value+gradient evaluations{slice_note}")
    summary["figures"] = [str(p) for p in figs]


HEATMAP_CELL_BYTES = 256
"""One cell of a heatmap [B]: its coordinates and the design outputs of the sweep's per-cell function."""
VEHICLE_BYTES = 4096
"""Working set of one simulated vehicle [B] (as :attr:`mcdesign.monospinner.study.MonospinnerStudy.VEHICLE_BYTES`)."""


def check_workload(config: MonospinnerConfig) -> None:
    """Refuse, before any optimization, maps and Monte Carlo runs that exceed :data:`mcdesign.sweeps.LIMITS` or
    the memory (:func:`mcdesign.sweeps.check_memory`): the Fig. 6 heatmap's cells (``optimize.heatmap.resolution``),
    the Monte Carlo map's vehicle-steps, and the steps and vehicles of the objective's and the re-check's runs."""
    ocfg, dcfg = config.optimize, config.design
    assert ocfg is not None  # make_problem refuses a config without an optimize block
    rate = config.control.rate_hz
    mc, ev, hm = ocfg.montecarlo, ocfg.evaluate, ocfg.heatmap
    uses_mc = ocfg.effective_weights[1] > 0
    runs = [("optimize.montecarlo", mc.vehicles * ocfg.starts, mc.duration_s * rate * mc.substeps, uses_mc),
            ("optimize.evaluate", ev.vehicles, ev.duration_s * rate, ev.enabled)]
    for field, vehicles, steps, used in runs:
        if used:
            check_limit("steps", steps, "control.rate_hz", forceable=False)
            check_limit("vehicle_steps", vehicles * steps, f"{field}.vehicles", forceable=False)
            check_memory(vehicles * VEHICLE_BYTES, f"{field}.vehicles", f"{vehicles} vehicles")
    if not hm.enabled or dcfg is None:
        return
    maps = [("optimize.heatmap.resolution", hm.resolution, hm.results is None)]
    maps.append(("optimize.heatmap.montecarlo_resolution", hm.montecarlo_resolution,
                 hm.montecarlo_results is None and uses_mc))
    for field, resolution, used in maps:
        if not used:
            continue
        nx, ny = dcfg.counts_at(resolution)
        check_limit("cells", nx * ny, field, forceable=False)
        check_memory(nx * ny * HEATMAP_CELL_BYTES * RESULT_OVERHEAD, field, f"a heatmap of {nx} x {ny} cells")
        if field.endswith("montecarlo_resolution"):
            map_steps = nx * ny * mc.vehicles * mc.duration_s * rate * mc.substeps
            check_limit("vehicle_steps", map_steps, field, forceable=False)


def run_optimize(config: MonospinnerConfig, out: Path | None = None, *, verbose: bool = True) -> dict:
    """``mcdesign optimize CONFIG --out DIR``: optimize, re-evaluate, and (with ``out``) save the path, the figures
    and ``DIR/optimize.json``. Returns the summary (JSON-able)."""
    setup, ocfg, prob = make_problem(config)
    check_workload(config)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
    ws, wm = weights = ocfg.effective_weights
    t0 = time.time()
    comp = Compiled.of(prob, ocfg.learning_rate, ocfg.iterations)
    u0, screen_evals = draw_starts(comp, ocfg.starts, ocfg.initial, ocfg.seed, weights)
    t_start = time.time()
    res = optimize(comp, u0, weights, ocfg.iterations, verbose=verbose)
    t_opt = time.time() - t_start
    x_best = res["best_x"]
    x_ref = np.array(ocfg.reference) if ocfg.reference is not None else prob.x_config
    names = [v.name for v in prob.variables]
    summary = {"objective": ocfg.objective, "weights": {"saturation": ws, "montecarlo": wm}, "variables": names,
               "bounds": [[v.lo, v.hi] for v in prob.variables],
               "best": dict(zip(names, x_best.tolist())), "reference": dict(zip(names, x_ref.tolist())),
               "best_loss": res["best_loss"], "evaluations": {"value_and_gradient": res["evaluations"],
                                                             "start_screening": screen_evals},
               "starts": ocfg.starts, "iterations": ocfg.iterations,
               "time_s": {"optimization_incl_compile": round(t_opt + (t_start - t0), 2), "loop": round(t_opt, 2)},
               "best_per_start": {"x": res["best_x_per_start"].tolist(), "loss": res["best_loss_per_start"].tolist()}}
    # exact re-evaluation: closed form and a fresh Monte Carlo with new seeds, best vs reference design
    cf = closed_form(comp, np.stack([x_best, x_ref]), ocfg.starts)
    summary["closed_form"] = {"best": cf[0], "reference": cf[1]}
    ev = ocfg.evaluate
    if ev.enabled:
        fmc, _ = fresh_montecarlo_fn(prob, ev)
        keys = vehicle_keys(ev.seed, jnp.arange(1), ev.vehicles)[0]
        te = time.time()
        mb = _np(fmc(jnp.asarray(x_best), keys))
        mr = _np(fmc(jnp.asarray(x_ref), keys))
        summary["fresh_montecarlo"] = {
            "vehicles": ev.vehicles, "duration_s": ev.duration_s, "seed": ev.seed,
            "failure_distance": ev.failure_distance, "best": to_jsonable(mb), "reference": to_jsonable(mr),
            "time_s": round(time.time() - te, 2)}
        summary["comparison"] = failure_comparison({"best": int(mb["failures"]), "reference": int(mr["failures"])},
                                                   ev.vehicles)
    if out is not None:
        save_npz(out / "optimize_path.npz", u=res["u"], x=np.asarray(prob.to_x(jnp.asarray(res["u"]))),
                 loss=res["loss"], accepted=res["accepted"], lo=prob.lo, hi=prob.hi, best_x=x_best,
                 **{f"terms_{k}": v for k, v in res["terms"].items()})
    if ocfg.heatmap.enabled and config.design is not None:
        _heatmaps(prob, comp, config, res, x_best, x_ref, names, summary, out)
    summary = to_jsonable(summary)
    if out is not None:
        atomic_write_bytes(out / "optimize.json", json.dumps(summary, indent=1).encode())
    return summary
