"""Grid sweeps over a design variable (the electronics position of Section 5.2): chunked, vmapped, sharded over
devices (and processes), checkpointed after every chunk, resumable, written atomically as one labeled file.

Stages (each checkpointed per chunk under ``OUT/checkpoints``):

1. ``hover1``: the hover solution of every cell from the closed-form initial guesses;
2. ``design``: hover again with the pass-1 solutions of the four neighbouring cells as extra starts
   (continuation: the lowest-thrust physical solution wins, so the map shows no spurious branch jumps), then
   the linear model, controllability and the saturation probability (46)-(54);
3. ``montecarlo`` (if requested): the nonlinear Monte Carlo test of Section 5.2.2 (:mod:`mcdesign.monospinner.loop`).

Every chunk has the same padded size, so a resumed sweep computes exactly what an uninterrupted one would; a
manifest records the config hash and refuses checkpoints of another config. Randomness: one seed per sweep,
split per (cell, vehicle) global index (:func:`mcdesign.engine.vehicle_keys`).

Multi-process (``jax.distributed``): process ``p`` of ``P`` evaluates the chunks ``i`` with ``i % P == p`` on
its local devices and writes their checkpoints (a shared filesystem is assumed); after a barrier, process 0
gathers them into the results file.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import yaml

from .. import __version__
from ..config import ConfigError
from .schema import parse_design, parse_sweep
from ..results import load_npz, save_npz, write_dataset

__all__ = ["run_sweep", "Grid", "make_grid", "evaluate_design_cells"]


class Grid:
    """A regular 2-D grid of the varied point's (x, y); cells are flattened row-major over (y, x)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, z: float = 0.0):
        self.x, self.y, self.z = np.asarray(x), np.asarray(y), float(z)
        X, Y = np.meshgrid(self.x, self.y)
        self.xy = np.stack([X.ravel(), Y.ravel()], axis=1)

    @property
    def shape(self):
        return (self.y.size, self.x.size)

    @property
    def n(self):
        return self.xy.shape[0]

    def neighbours(self) -> np.ndarray:
        """Indices of the 4 neighbours of every cell (-1 where outside): ``(n, 4)``."""
        ny, nx = self.shape
        j, i = np.divmod(np.arange(self.n), nx)
        out = []
        for dj, di in ((0, -1), (0, 1), (-1, 0), (1, 0)):
            jj, ii = j + dj, i + di
            ok = (jj >= 0) & (jj < ny) & (ii >= 0) & (ii < nx)
            out.append(np.where(ok, jj * nx + ii, -1))
        return np.stack(out, axis=1)


def make_grid(d: dict) -> Grid:
    return Grid(d["x"], d["y"], d["z"])


# ------------------------------------------------------------------------------------------------------------
# per-cell evaluation (pure JAX)
# ------------------------------------------------------------------------------------------------------------

def _cell_params(components, aero, vary: str, z: float, xy, dtype):
    from .vehicle import vehicle_from_components

    c = components.with_point(vary, jnp.stack([xy[0], xy[1], jnp.asarray(z, xy.dtype)]))
    return vehicle_from_components(c, aero).astype(dtype)


def _hover_pass1(components, aero, vary, z, opts, dtype):
    from .hover import solve_hover

    def f(xy):
        h = solve_hover(_cell_params(components, aero, vary, z, xy, dtype), opts)
        return {"omega_BE_B": h.omega_BE_B, "code": h.code.astype(jnp.int32)}

    return jax.jit(jax.vmap(f))


def _design_fn(components, aero, vary, z, opts, dtype, control, noise):
    from .analysis import design
    from .saturation import saturation_of_design

    def f(xy, guesses):
        p = _cell_params(components, aero, vary, z, xy, dtype)
        d = design(p, control["lqr_costs"], opts, omega_guess=guesses)
        h = d.hover
        out = {
            "omega_BE_B": h.omega_BE_B, "hover_code": h.code.astype(jnp.int32), "hover_ok": h.ok,
            "f_bar": h.f, "omega_bar": h.omega, "Omega_bar": h.Omega, "thrust_fraction": h.f / p.max_thrust,
            "mass": p.mass, "r_P_x": p.r_P_B[0], "r_P_y": p.r_P_B[1],
            "controllable": d.controllable, "lqr_ok": d.lqr_ok,
        }
        if noise is not None:
            s = saturation_of_design(d, noise, control)
            ok = s.ok & h.ok
            nan = jnp.asarray(jnp.nan, dtype)
            out.update({"std_u": jnp.where(ok, s.std_u, nan), "log10_p_sat": jnp.where(ok, s.log10_p_sat, nan),
                        "log10_p_below_zero": jnp.where(ok, s.log10_p_below_zero, nan),
                        "spectral_radius": jnp.where(ok, s.spectral_radius, nan), "saturation_ok": ok})
        return out

    return jax.jit(jax.vmap(f))


def evaluate_design_cells(setup, design_cfg: dict, xy: np.ndarray, guesses: np.ndarray | None = None,
                          dtype=jnp.float64) -> dict:
    """Design + saturation metrics for positions ``xy`` (n, 2) (no chunking; used by tests and notebooks)."""
    comp, aero = setup.vehicle_data
    fn = _design_fn(comp, aero, design_cfg["vary"], design_cfg["z"], setup.opts, dtype, setup.control, setup.noise)
    if guesses is None:
        guesses = np.full((xy.shape[0], 1, 3), np.nan)
    return jax.tree.map(np.asarray, fn(jnp.asarray(xy, dtype), jnp.asarray(guesses, dtype)))


# ------------------------------------------------------------------------------------------------------------
# chunking, sharding, checkpoints
# ------------------------------------------------------------------------------------------------------------

def _process_info():
    return jax.process_index(), jax.process_count()


def _shard(tree, n_pad_to: int):
    """Put the leading axis of every leaf across the local devices (padded to a multiple of their count)."""
    devs = jax.local_devices()
    if len(devs) == 1:
        return tree
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devs), ("cells",))
    sh = NamedSharding(mesh, PartitionSpec("cells"))
    return jax.tree.map(lambda a: jax.device_put(a, sh), tree)


def padded_chunk_size(chunk: int) -> int:
    nd = len(jax.local_devices())
    return int(np.ceil(chunk / nd) * nd)


def _pad(a: np.ndarray, size: int) -> np.ndarray:
    if a.shape[0] == size:
        return a
    reps = np.repeat(a[-1:], size - a.shape[0], axis=0)
    return np.concatenate([a, reps], axis=0)


class Checkpoints:
    """Per-chunk checkpoint files of one sweep, guarded by a manifest of the config hash."""

    def __init__(self, out: Path, config_hash: str, meta: dict, restart: bool = False):
        self.dir = out / "checkpoints"
        self.manifest = self.dir / "manifest.json"
        pid, _ = _process_info()
        if self.manifest.exists():
            old = json.loads(self.manifest.read_text())
            if old.get("config_hash") != config_hash or restart:
                if pid == 0:
                    why = "--restart given" if restart else "the config changed"
                    print(f"mcdesign: discarding checkpoints in {self.dir} ({why})", file=sys.stderr)
                    shutil.rmtree(self.dir)
                _barrier("ckpt-clean")
        if pid == 0 and not self.manifest.exists():
            from ..results import atomic_write_bytes

            atomic_write_bytes(self.manifest, json.dumps({"config_hash": config_hash, **meta}, indent=1).encode())
        _barrier("ckpt-manifest")

    def path(self, stage: str, i: int) -> Path:
        return self.dir / f"{stage}_{i:05d}.npz"

    def has(self, stage: str, i: int) -> bool:
        return self.path(stage, i).exists()

    def save(self, stage: str, i: int, arrays: dict) -> None:
        save_npz(self.path(stage, i), **arrays)

    def load(self, stage: str, i: int) -> dict:
        return load_npz(self.path(stage, i))


def _barrier(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def run_chunks(stage: str, n: int, chunk: int, ckpt: Checkpoints, compute, desc: str, unit: str = "cell"):
    """Evaluate ``compute(start, stop) -> dict of arrays`` for every chunk not yet checkpointed (this process's
    share), checkpointing each; then return the concatenation over all chunks (after a barrier)."""
    from tqdm.auto import tqdm

    pid, nproc = _process_info()
    n_chunks = int(np.ceil(n / chunk))
    mine = [i for i in range(n_chunks) if i % nproc == pid]
    todo = [i for i in mine if not ckpt.has(stage, i)]
    if len(todo) < len(mine) and pid == 0:
        print(f"mcdesign: {stage}: resuming, {len(mine) - len(todo)}/{len(mine)} chunks already done", file=sys.stderr)
    bar = tqdm(total=sum(min(chunk, n - i * chunk) for i in todo), desc=desc, unit=unit, disable=pid != 0 or not todo,
               dynamic_ncols=True, mininterval=0.5)
    for i in todo:
        start, stop = i * chunk, min(n, (i + 1) * chunk)
        res = compute(start, stop)
        ckpt.save(stage, i, res)
        bar.update(stop - start)
    bar.close()
    _barrier(f"stage-{stage}")
    parts = [ckpt.load(stage, i) for i in range(n_chunks)]
    return {k: np.concatenate([p[k] for p in parts], axis=0) for k in parts[0]}


# ------------------------------------------------------------------------------------------------------------
# the sweep
# ------------------------------------------------------------------------------------------------------------

def config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_sweep(cfg: dict, out: Path, *, resume: bool = False, restart: bool = False, config_path=None,
              record: int = 0) -> Path:
    """``mcdesign sweep``: evaluate every cell of the configured grid; returns the results file path."""
    from .analyze import load_setup

    setup = load_setup(cfg)
    if setup.vehicle_kind != "components":
        raise ConfigError("vehicle", "a sweep needs the components form of the vehicle (vehicle.components)")
    if "design" not in cfg:
        raise ConfigError("design", "missing required block (the grid over the varied point)")
    dcfg = parse_design(cfg["design"])
    comp, aero = setup.vehicle_data
    if dcfg["vary"] not in comp.names:
        raise ConfigError("design.vary", f"unknown point {dcfg['vary']!r} (points: {', '.join(comp.names)})")
    scfg = parse_sweep(cfg.get("sweep", {}))
    metrics = scfg["metrics"]
    if "saturation" in metrics and setup.noise is None:
        raise ConfigError("noise", "the saturation metric needs a noise block")
    mc_cfg = None
    if "montecarlo" in metrics:
        from .loop import parse_montecarlo

        if setup.noise is None:
            raise ConfigError("noise", "the montecarlo metric needs a noise block")
        mc_cfg = parse_montecarlo(cfg.get("montecarlo", {}))
    if cfg.get("backend", "native") not in ("native", "mjx"):
        raise ConfigError("backend", f"must be 'native' or 'mjx', got {cfg.get('backend')!r}")
    if mc_cfg is not None and mc_cfg["implementation"] == "fused" and cfg.get("backend", "native") != "native":
        raise ConfigError("montecarlo.implementation", "fused is a native-backend kernel; use implementation: "
                          "engine with backend: mjx")
    dtype = jnp.float32 if scfg["precision"] == "float32" else jnp.float64
    grid = make_grid(dcfg)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    chash = config_hash(cfg)
    chunk = padded_chunk_size(min(scfg["chunk_size"], grid.n))
    ckpt = Checkpoints(out, chash, {"chunk_size": chunk, "n_cells": grid.n, "version": __version__}, restart=restart)
    t0 = time.time()

    # Stage 1: hover from closed-form guesses.
    f1 = _hover_pass1(comp, aero, dcfg["vary"], dcfg["z"], setup.opts, dtype)
    xy_all = grid.xy

    def compute1(a, b):
        xy = _shard(jnp.asarray(_pad(xy_all[a:b], chunk), dtype), chunk)
        r = jax.tree.map(np.asarray, f1(xy))
        return {k: v[: b - a] for k, v in r.items()}

    if scfg["hover_continuation"]:
        h1 = run_chunks("hover1", grid.n, chunk, ckpt, compute1, "hover (pass 1)")
        nb = grid.neighbours()
        ok1 = h1["code"] == 0
        guess = np.where((nb >= 0)[..., None] & ok1[np.maximum(nb, 0)][..., None], h1["omega_BE_B"][np.maximum(nb, 0)],
                         np.nan)
    else:
        guess = np.full((grid.n, 1, 3), np.nan)

    # Stage 2: design with continuation + saturation.
    f2 = _design_fn(comp, aero, dcfg["vary"], dcfg["z"], setup.opts, dtype, setup.control,
                    setup.noise if "saturation" in metrics else None)

    def compute2(a, b):
        xy = jnp.asarray(_pad(xy_all[a:b], chunk), dtype)
        g = jnp.asarray(_pad(guess[a:b], chunk), dtype)
        r = jax.tree.map(np.asarray, f2(*_shard((xy, g), chunk)))
        return {k: v[: b - a] for k, v in r.items()}

    res = run_chunks("design", grid.n, chunk, ckpt, compute2, "design + saturation")

    # Stage 3: Monte Carlo.
    trajectories = None
    if mc_cfg is not None:
        backend = cfg.get("backend", "native")
        if backend == "mjx":
            from .mjx import run_montecarlo_stage  # MuJoCo imports stay inside mcdesign.monospinner.mjx
        else:
            from .loop import run_montecarlo_stage

        mc, trajectories = run_montecarlo_stage(setup, dcfg, mc_cfg, grid, res, ckpt, scfg["seed"], dtype,
                                                record=record)
        res.update(mc)
    elapsed = time.time() - t0
    path = out / "results.nc"
    if jax.process_index() == 0:
        ds = to_dataset(grid, res, cfg, dcfg, setup, scfg, mc_cfg, elapsed)
        write_dataset(ds, path)
        if trajectories is not None:
            save_npz(out / "trajectories.npz", **trajectories)
        from .plots import plot_results

        for p in plot_results(out):
            print(f"figure: {p}", file=sys.stderr)
    _barrier("sweep-done")
    return path


def to_dataset(grid: Grid, res: dict, cfg, dcfg, setup, scfg, mc_cfg, elapsed: float):
    import xarray as xr

    ny, nx = grid.shape
    data_vars = {}
    units = {"f_bar": "N", "omega_bar": "rad/s", "Omega_bar": "rad/s", "std_u": "N", "mass": "kg", "r_P_x": "m",
             "r_P_y": "m", "median_final_distance": "m"}
    for k, v in res.items():
        if k == "omega_BE_B":
            data_vars["omega_bar_BE_B"] = (("y", "x", "axis"), v.reshape(ny, nx, 3), {"units": "rad/s"})
            continue
        data_vars[k] = (("y", "x"), v.reshape(ny, nx), {"units": units[k]} if k in units else {})
    ds = xr.Dataset(data_vars, coords={"x": ("x", grid.x, {"units": "m", "long_name": f"{dcfg['vary']} x (design frame)"}),
                                       "y": ("y", grid.y, {"units": "m", "long_name": f"{dcfg['vary']} y (design frame)"}),
                                       "axis": ("axis", np.array(["x", "y", "z"]))})
    ds.attrs.update({
        "title": "mcdesign sweep over the " + dcfg["vary"] + " position",
        "mcdesign_version": __version__,
        "config_yaml": yaml.safe_dump(cfg, sort_keys=False),
        "metrics": ",".join(scfg["metrics"]),
        "precision": scfg["precision"],
        "seed": scfg["seed"],
        "control_rate_hz": setup.control["rate_hz"],
        "noise_measurement_std": json.dumps(np.asarray(setup.noise["measurement"]).tolist()) if setup.noise else "",
        "noise_actuator_std": float(setup.noise["actuator"]) if setup.noise else float("nan"),
        "chosen_x": float(dcfg["chosen"][0]) if dcfg["chosen"] is not None else float("nan"),
        "chosen_y": float(dcfg["chosen"][1]) if dcfg["chosen"] is not None else float("nan"),
        "elapsed_s": float(elapsed),
        "hover_codes": json.dumps({str(k): v for k, v in __import__("mcdesign.monospinner.hover", fromlist=["x"]).HOVER_REASONS.items()}),
    })
    if mc_cfg is not None:
        ds.attrs["montecarlo"] = json.dumps({k: v for k, v in mc_cfg.items() if not k.startswith("_")}, default=str)
    return ds
