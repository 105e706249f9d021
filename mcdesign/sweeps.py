"""The one sweep driver: a grid of cells, stages evaluated chunk by chunk, checkpoints, resume, sharding over
devices and processes, and one labeled results file, for every model's study.

A model describes its study as a :class:`Study`: the grid axes, the stages to run per chunk of cells, and how
the per-cell arrays become an ``xarray.Dataset``. :func:`run_sweep` does the rest, the same way for every model:

* cells are the row-major (C order) flattening of the grid axes; cell ``i`` has the global index ``i``, which
  is what the studies fold into their random keys, so results do not depend on chunking, devices or resumes;
* each :class:`Stage` runs over its cells in chunks of ``chunk_size`` (padded to a multiple of the local device
  count by repeating the last cell, so every chunk has the same shape and compiles once); its ``compute``
  sees the global cell indices of one chunk and the complete results of the earlier stages;
* with an output folder (locked against a second sweep), every finished chunk is checkpointed as
  ``OUT/checkpoints/STAGE_cFIRST_nCOUNT.npz`` (self-describing: stage, cells, config hash, format) next to a
  manifest holding the config hash: rerunning the same command continues where it stopped (with any chunk
  size or device count), a changed config or ``restart=True`` discards the checkpoints, a damaged checkpoint
  is recomputed, and the results file is written atomically at the end;
* with ``jax.distributed`` initialized, process ``p`` of ``P`` evaluates the chunks ``i`` with ``i % P == p``
  (a shared filesystem is assumed); after a barrier, process 0 gathers them and writes the results.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import logging
import os
import platform
import shutil
import socket
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Protocol, Sequence, runtime_checkable

import jax
import numpy as np
import yaml
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .version import __version__
from .cf import CONVENTIONS
from .config import ConfigError
from .logs import Progress, logger
from .timing import Timer
from .results import atomic_write_bytes, load_npz, remove_stale_temporaries, save_npz, write_dataset

__all__ = ["Axis", "Grid", "Stage", "Study", "CheckpointStore", "OutputLock", "run_sweep", "shard", "pad_rows",
           "padded_chunk_size", "config_hash", "check_output_folder", "provenance", "git_commit", "package_versions",
           "PROVENANCE_PACKAGES", "check_workload", "memory_bytes", "LIMITS"]

Arrays = Mapping[str, np.ndarray]


class Axis(NamedTuple):
    """One grid dimension: its name in the Dataset, its coordinate values and their attributes
    (``long_name``, ``units``)."""

    name: str
    values: np.ndarray
    attrs: Mapping[str, Any] = {}


class Grid:
    """The cartesian product of :class:`Axis` values; cells are flattened row-major (the last axis fastest)."""

    def __init__(self, axes: Sequence[Axis]):
        self.axes = tuple(Axis(a.name, np.asarray(a.values), dict(a.attrs)) for a in axes)
        self.shape = tuple(a.values.size for a in self.axes)
        self.n = int(np.prod(self.shape)) if self.shape else 1

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def values(self, name: str) -> np.ndarray:
        """The coordinate of axis ``name`` at every cell: ``(n,)``."""
        i = self.dims.index(name)
        idx = np.unravel_index(np.arange(self.n), self.shape)[i]
        return self.axes[i].values[idx]

    def coords(self) -> dict:
        return {a.name: (a.name, a.values, dict(a.attrs)) for a in self.axes}

    def reshape(self, flat: np.ndarray) -> np.ndarray:
        """``(n, ...)`` per-cell values as ``(*shape, ...)``."""
        return np.asarray(flat).reshape(self.shape + np.shape(flat)[1:])


class Stage(NamedTuple):
    """One pass over the cells.

    ``compute(cells, done) -> arrays``: ``cells`` the global indices of one chunk (padded, so always
    ``padded_chunk_size(chunk_size)`` long), ``done`` the complete per-cell results of the earlier stages;
    it returns arrays with the leading axis ``len(cells)``. ``select(done) -> cells`` limits the stage to some
    cells (default: all); the others get ``fill[name]``, by default a missing value: NaN for floats, and NaN for
    integers too (an integer output of a limited stage, a count, becomes float64, so that ``mean``/``sum`` over
    the cells skip the cells the stage did not run); bools default to False. ``block = (lo, hi)`` makes the
    stage one of several that share the grid (a ``grid:`` sweep's groups): it runs only cells ``lo <= i < hi``
    (``select`` picks among them), and its outputs outside the block belong to the other stages.
    """

    name: str
    label: str
    chunk_size: int
    compute: Callable[[np.ndarray, Arrays], Arrays]
    select: Callable[[Arrays], np.ndarray] | None = None
    fill: Mapping[str, Any] = {}
    unit: str = "cell"
    block: tuple[int, int] | None = None


@runtime_checkable
class Study(Protocol):
    """What a model hands the driver (see :class:`mcdesign.models.ModelSpec`).

    ``model``: the registry name written into the results; ``config``: the validated config (hashed for the
    checkpoints, stored in the results); ``seed``: the root of every random key.
    """

    model: str
    config: Any
    seed: int

    def axes(self) -> Sequence[Axis]: ...

    def stages(self, grid: Grid) -> Sequence[Stage]: ...

    def to_dataset(self, grid: Grid, results: Arrays):
        """The per-cell ``results`` (leading axis ``grid.n``) as an ``xarray.Dataset`` over the grid dims."""

    def trajectories(self, n: int, results: Arrays) -> dict[str, np.ndarray] | None:
        """``n`` recorded closed loops of the study's chosen cell (``--record N``), or None."""

    def plot(self, ds, out: Path) -> list[Path]: ...


# ------------------------------------------------------------------------------------------------------------
# devices and processes
# ------------------------------------------------------------------------------------------------------------

def padded_chunk_size(chunk: int) -> int:
    """``chunk`` rounded up to a multiple of the local device count."""
    nd = len(jax.local_devices())
    return int(np.ceil(chunk / nd) * nd)


def pad_rows(a: np.ndarray, size: int) -> np.ndarray:
    """``a`` padded along its leading axis to ``size`` rows by repeating its last row."""
    a = np.asarray(a)
    if a.shape[0] == size:
        return a
    return np.concatenate([a, np.repeat(a[-1:], size - a.shape[0], axis=0)], axis=0)


def shard(tree):
    """Put the leading axis of every leaf across the local devices (its length a multiple of their count)."""
    devs = jax.local_devices()
    if len(devs) == 1:
        return tree
    sh = NamedSharding(Mesh(np.array(devs), ("cells",)), PartitionSpec("cells"))
    return jax.tree.map(lambda a: jax.device_put(a, sh), tree)


def _barrier(name: str) -> None:
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def _log(msg: str, level: int = logging.INFO) -> None:
    if jax.process_index() == 0:
        logger.log(level, msg)


# ------------------------------------------------------------------------------------------------------------
# checkpoints and the output folder
# ------------------------------------------------------------------------------------------------------------

CHECKPOINT_FORMAT = 2


def config_hash(config: Any) -> str:
    """A short hash of a config (a ConfigModel or plain data) and the package version."""
    data = config.to_dict() if hasattr(config, "to_dict") else config
    text = json.dumps({"config": data, "version": __version__}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class OutputLock:
    """An exclusive lock on an output folder: ``OUT/.lock`` holds the host and pid of the sweep that writes
    there. A second sweep into the same folder is refused (a :class:`ConfigError` naming the holder); a lock
    whose process is gone (same host) is taken over with a message."""

    def __init__(self, out: Path):
        self.path = out / ".lock"
        self.held = False

    def __enter__(self):
        me = {"host": socket.gethostname(), "pid": os.getpid()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
            except FileExistsError:
                holder = self._holder()
                if holder is not None and not self._stale(holder):
                    raise ConfigError("--out", f"{self.path.parent} is in use by another sweep (pid "
                                      f"{holder.get('pid')} on {holder.get('host')}); wait for it, or use "
                                      f"another folder") from None
                _log(f"taking over the stale lock {self.path} (its process {holder} is gone)", logging.WARNING)
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self.held = True
            return self
        raise ConfigError("--out", f"could not lock {self.path.parent}")

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
        return False

    def _holder(self) -> dict | None:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None  # unreadable: a lock written by a process killed mid-write

    @staticmethod
    def _stale(holder: dict) -> bool:
        if holder.get("host") != socket.gethostname():
            return False  # another host's process cannot be checked: assume it runs
        try:
            os.kill(int(holder["pid"]), 0)
        except ProcessLookupError:
            return True
        except (PermissionError, KeyError, TypeError, ValueError):
            return False
        return False


def check_output_folder(out: Path) -> None:
    """Refuse, before any work, an output path that is a file, cannot be created or is not writable."""
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError("--out", f"cannot create {out} ({e.strerror})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ConfigError("--out", f"{out} is not writable")


class CheckpointStore:
    """Per-chunk results of one sweep: files under ``OUT/checkpoints`` or, without ``out``, memory.

    A checkpoint ``STAGE_cFIRST_nCOUNT.npz`` holds the chunk's arrays and describes itself: stage, global cell
    indices, config hash and format version, all verified on load. A file that does not verify (truncated,
    another config's, another stage's) is reported by name and its cells are computed again. Checkpoints are
    keyed by cells, not by chunk positions, so a sweep resumed with another chunk size or device count reuses
    every cell already done.
    """

    def __init__(self, out: Path | None, chash: str, restart: bool):
        self.dir = None if out is None else out / "checkpoints"
        self.hash = chash
        self.memory: dict[tuple[str, int], dict] = {}
        if self.dir is None:
            return
        manifest = self.dir / "manifest.json"
        if jax.process_index() == 0:
            old = None
            if manifest.exists():
                try:
                    old = json.loads(manifest.read_text()).get("config_hash")
                except (OSError, ValueError, AttributeError):
                    _log(f"unreadable manifest {manifest}: discarding the checkpoints", logging.WARNING)
            if self.dir.exists() and (restart or old != self.hash):
                if any(self.dir.glob("*.npz")):
                    why = "--restart given" if restart else ("the config changed" if old else "no valid manifest")
                    _log(f"discarding checkpoints in {self.dir} ({why})")
                shutil.rmtree(self.dir)
            remove_stale_temporaries(self.dir)
            if not manifest.exists():
                atomic_write_bytes(manifest, json.dumps({"config_hash": self.hash, "format": CHECKPOINT_FORMAT,
                                                         "version": __version__}).encode())
        _barrier("checkpoints-ready")

    def save(self, stage: str, cells: np.ndarray, arrays: Arrays) -> None:
        record = {**{k: np.asarray(v) for k, v in arrays.items()}, "_cells": np.asarray(cells, np.int64),
                  "_stage": np.array(stage), "_config_hash": np.array(self.hash),
                  "_format": np.array(CHECKPOINT_FORMAT)}
        if self.dir is None:
            self.memory[(stage, int(cells[0]))] = record
        else:
            save_npz(self.dir / f"{stage}_c{int(cells[0]):09d}_n{len(cells)}.npz", **record)

    def _verified(self, path: Path, stage: str) -> dict | None:
        try:
            rec = load_npz(path)
        except Exception as e:  # noqa: BLE001 - a damaged zip/npy raises many kinds of error
            _log(f"checkpoint {path} is unreadable ({type(e).__name__}): recomputing its cells", logging.WARNING)
            return None
        meta_ok = (str(rec.get("_stage", "")) == stage and str(rec.get("_config_hash", "")) == self.hash
                   and int(rec.get("_format", -1)) == CHECKPOINT_FORMAT and "_cells" in rec)
        if not meta_ok or any(np.shape(v)[:1] != rec["_cells"].shape for k, v in rec.items() if not k.startswith("_")):
            _log(f"checkpoint {path} belongs to another sweep or is malformed: recomputing its cells", logging.WARNING)
            return None
        return rec

    def load_stage(self, stage: str) -> dict[int, dict]:
        """Every verified checkpoint of ``stage``: global cell index -> row of arrays (as one record per file)."""
        if self.dir is None:
            recs = [r for (s_, _), r in self.memory.items() if s_ == stage]
        else:
            recs = [r for p in sorted(self.dir.glob(f"{stage}_c*.npz")) if (r := self._verified(p, stage))]
        return recs


def _filled_dtype(a: np.ndarray, fill) -> np.dtype:
    """The dtype of a limited stage's output ``a`` over every cell: its own, but float64 for an integer output
    filled with a missing value (NaN)."""
    if np.issubdtype(a.dtype, np.integer) and isinstance(fill, float) and np.isnan(fill):
        return np.dtype(np.float64)
    return a.dtype


def _default_fill(a: np.ndarray):
    """The value of a limited stage's output ``a`` in the cells it does not run: False for bools, else NaN (a
    missing value)."""
    return False if a.dtype == bool else np.nan


def _run_stage(stage: Stage, grid: Grid, done: Arrays, store: CheckpointStore, progress: bool,
               timer: Timer) -> dict:
    with timer.section(stage.name):
        return _compute_stage(stage, grid, done, store, progress, timer)


def _stage_cells(stage: Stage, n: int, done: Arrays) -> np.ndarray:
    """The global indices of the cells ``stage`` runs (of ``n``): its ``select`` or, without one, every cell of
    its block."""
    if stage.select is not None:
        return np.asarray(stage.select(done), dtype=np.int64)
    lo, hi = stage.block or (0, n)
    return np.arange(lo, hi, dtype=np.int64)


def _compute_stage(stage, grid, done, store, progress, timer) -> dict:
    cells = _stage_cells(stage, grid.n, done)
    if cells.size == 0:
        return {}
    chunk = padded_chunk_size(max(1, min(stage.chunk_size, cells.size)))
    have = {}
    for rec in store.load_stage(stage.name):
        for j, c in enumerate(rec["_cells"]):
            have[int(c)] = (rec, j)
    _barrier(f"stage-{stage.name}-listed")
    todo_cells = np.array([c for c in cells if int(c) not in have], dtype=np.int64)
    if todo_cells.size < cells.size:
        _log(f"{stage.name}: resuming, {cells.size - todo_cells.size}/{cells.size} cells already done")
    n_chunks = int(np.ceil(todo_cells.size / chunk))
    pid, nproc = jax.process_index(), jax.process_count()
    mine = [i for i in range(n_chunks) if i % nproc == pid]
    bar = Progress(sum(min(chunk, todo_cells.size - i * chunk) for i in mine), stage.label, stage.unit,
                   enabled=progress and pid == 0)
    for i in mine:
        part = todo_cells[i * chunk:(i + 1) * chunk]
        res = stage.compute(pad_rows(part, chunk), done)
        store.save(stage.name, part, {k: np.asarray(v)[: part.size] for k, v in res.items()})
        bar.update(part.size)
    bar.close()
    _barrier(f"stage-{stage.name}")
    with timer.section("gather"):
        return _gather(stage, grid, cells, store)


def _gather(stage, grid, cells, store) -> dict:
    have = {}
    for rec in store.load_stage(stage.name):
        for j, c in enumerate(rec["_cells"]):
            have[int(c)] = (rec, j)
    missing = [int(c) for c in cells if int(c) not in have]
    if missing:
        raise RuntimeError(f"stage {stage.name}: {len(missing)} cells have no checkpoint after the stage "
                           f"(first: {missing[0]})")
    first_rec = have[int(cells[0])][0]
    out = {}
    for k in (k for k in first_rec if not k.startswith("_")):
        got = np.stack([have[int(c)][0][k][have[int(c)][1]] for c in cells])
        if cells.size == grid.n and stage.select is None:
            out[k] = got
            continue
        if stage.select is None:  # a block's stage: the other cells are the other blocks', overwritten by them
            full = np.zeros((grid.n,) + got.shape[1:], dtype=got.dtype)
        else:
            fill = stage.fill.get(k, _default_fill(got))
            full = np.full((grid.n,) + got.shape[1:], fill, dtype=_filled_dtype(got, fill))
        full[cells] = got
        out[k] = full
    return out


# ------------------------------------------------------------------------------------------------------------
# resources: refuse what cannot run, warn about what runs long
# ------------------------------------------------------------------------------------------------------------

LIMITS = {"cells": 10_000_000, "vehicle_steps": 10**13}
"""Sanity limits of one sweep (above them ``force`` is needed): grid cells, and vehicle-steps (simulated
vehicles x integration steps, summed over the cells)."""

VEHICLE_STEPS_PER_S = 2e7
"""A rough throughput of the closed-loop engine per device [vehicle-steps/s] (CPU core order), for the ETA."""

LONG_RUN_S = 3600.0
"""Runs estimated longer than this [s] are announced with a warning and their ETA."""


def memory_bytes() -> tuple[int | None, str]:
    """The memory one chunk must fit in [B] and where it is: the first device's memory limit when JAX reports
    one (GPUs), else the machine's physical RAM (``os.sysconf``); ``None`` when neither is known."""
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - backends without memory statistics raise various errors
        stats = {}
    if stats.get("bytes_limit"):
        return int(stats["bytes_limit"]), f"{jax.devices()[0].device_kind} memory"
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")), "RAM"
    except (ValueError, OSError, AttributeError):
        return None, "RAM"


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_workload(study: Study, grid: Grid, *, force: bool = False) -> dict:
    """Refuse a sweep that cannot or should not run, before any stage; return its workload.

    ``study.workload(grid)`` (optional) gives ``cells``, ``vehicle_steps`` (vehicles x integration steps over
    every cell), ``bytes_per_chunk`` (the largest working set of one chunk) [B] and ``fields`` (which config
    field sets each of them). A chunk larger than the memory of :func:`memory_bytes` is a :class:`ConfigError`
    naming its field; more than :data:`LIMITS` cells or vehicle-steps one unless ``force``; a run estimated
    longer than :data:`LONG_RUN_S` at :data:`VEHICLE_STEPS_PER_S` per device logs a warning with its ETA.
    """
    w = dict(study.workload(grid)) if callable(getattr(study, "workload", None)) else {}
    w.setdefault("cells", grid.n)
    fields = {"cells": "grid", "vehicle_steps": "montecarlo", "bytes_per_chunk": "chunk_size",
              **w.pop("fields", {})}
    mem, where = memory_bytes()
    need = w.get("bytes_per_chunk")
    if need is not None and mem is not None and need > 0.8 * mem:
        raise ConfigError(fields["bytes_per_chunk"], f"one chunk needs about {_gib(need)}, more than the "
                          f"{_gib(mem)} of {where} allows; make it smaller")
    for key, limit in LIMITS.items():
        n = w.get(key)
        if n is not None and n > limit and not force:
            raise ConfigError(fields[key], f"{key.replace('_', '-')} {float(n):.3g} exceed the sanity limit "
                              f"{float(limit):.3g}; check the config, or pass --force (force=True) for a "
                              f"deliberately large run")
    if w.get("vehicle_steps"):
        eta = float(w["vehicle_steps"]) / (VEHICLE_STEPS_PER_S * max(1, jax.device_count()))
        w["eta_s"] = eta
        if eta > LONG_RUN_S:
            _log(f"a long run: {float(w['vehicle_steps']):.3g} vehicle-steps over {w['cells']} cells, estimated "
                 f"{eta / 3600:.3g} h on {jax.device_count()} {jax.devices()[0].device_kind} device(s)",
                 logging.WARNING)
    return w


# ------------------------------------------------------------------------------------------------------------
# the sweep
# ------------------------------------------------------------------------------------------------------------

def _merge(results: dict, stage: Stage, new: dict) -> None:
    """Add a stage's per-cell arrays to ``results``; a stage limited to some cells (``select``) only overwrites
    those cells of an output that an earlier stage of the same name pattern already made; so does a stage of a
    block (``block``)."""
    cells = None
    for k, v in new.items():
        if (stage.select is not None or stage.block is not None) and k in results and results[k].shape == v.shape:
            if cells is None:
                cells = _stage_cells(stage, v.shape[0], results)
            results[k][cells] = v[cells]
        else:
            results[k] = v


PROVENANCE_PACKAGES = ("jax", "jaxlib", "numpy", "scipy", "xarray", "h5netcdf", "h5py", "pydantic", "optax")
"""The distributions whose versions every results file records (attributes ``NAME_version``)."""


def git_commit(path: str | os.PathLike | None = None) -> str:
    """The commit (``git rev-parse HEAD``) of the git checkout in which git tracks the folder ``path`` (default:
    this package's folder); ``"unknown"`` where it does not: an installed package (``pip install .``), a folder
    git ignores (a virtual environment inside a checkout) or does not know, or no git."""
    here = Path(__file__).resolve().parent if path is None else Path(path)
    try:
        tracked = subprocess.run(["git", "ls-files", "--error-unmatch", "--", "."], cwd=here, capture_output=True,
                                 text=True, timeout=5)
        if tracked.returncode != 0:
            return "unknown"
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return r.stdout.strip() if r.returncode == 0 and r.stdout.strip() else "unknown"


def package_versions() -> dict[str, str]:
    """``{"NAME_version": version}`` of each of :data:`PROVENANCE_PACKAGES` as installed (``"unknown"`` when it
    is not)."""
    out = {}
    for name in PROVENANCE_PACKAGES:
        try:
            out[f"{name}_version"] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[f"{name}_version"] = "unknown"
    return out


def provenance(command: str | None = None) -> dict:
    """Attributes that say how a result was made: versions (:func:`package_versions`), git commit
    (:func:`git_commit`), platform, devices, the command that made it (``command``; default: the process's
    ``sys.argv``), UTC time, and the CF ``history`` line (time and command)."""
    devs = jax.devices()
    command = " ".join(sys.argv) if command is None else command
    date = datetime.now(timezone.utc).isoformat(timespec="seconds")
    return {"mcdesign_version": __version__, "git_commit": git_commit(), **package_versions(),
            "python_version": platform.python_version(), "platform": platform.platform(),
            "jax_backend": jax.default_backend(), "device_kind": devs[0].device_kind, "device_count": len(devs),
            "process_count": jax.process_count(), "command_line": command, "date_created": date,
            "history": f"{date} {command}"}


def run_sweep(study: Study, out: str | Path | None = None, *, restart: bool = False, record: int = 0,
              progress: bool = True, timer: Timer | None = None, force: bool = False, command: str | None = None):
    """Evaluate every cell of ``study`` and return its ``xarray.Dataset``.

    With ``out``: the folder is checked and locked first (one sweep per folder), checkpoints go to
    ``OUT/checkpoints`` (rerunning continues; ``restart`` discards them), the results to ``OUT/results.nc``
    (atomically), recorded trajectories (``record`` > 0) to ``OUT/trajectories.npz``, and the study's figures
    next to them. Without ``out`` nothing is written. The seconds of each stage (and the compilation inside
    it) go to the attribute ``timing_json`` (``timer`` may hold sections timed before, e.g. config loading).
    Before any stage, :func:`check_workload` refuses a chunk that cannot fit in memory and, unless ``force``,
    runs beyond :data:`LIMITS`. ``command``: what made the run, for the provenance (:func:`provenance`).
    """
    timer = Timer() if timer is None else timer
    if record < 0:
        raise ConfigError("--record", f"must be a non-negative number of trajectories, got {record}")
    out = None if out is None else Path(out)
    if out is None:
        return _sweep(study, None, restart, record, progress, timer, force, command)
    if jax.process_index() == 0:
        check_output_folder(out)
        remove_stale_temporaries(out)
        with OutputLock(out):
            return _sweep(study, out, restart, record, progress, timer, force, command)
    return _sweep(study, out, restart, record, progress, timer, force, command)


def _sweep(study: Study, out: Path | None, restart: bool, record: int, progress: bool, timer: Timer,
           force: bool = False, command: str | None = None):
    t0 = time.time()
    grid = Grid(study.axes())
    check_workload(study, grid, force=force)
    store = CheckpointStore(out, config_hash(study.config), restart)
    results: dict[str, np.ndarray] = {}
    for stage in study.stages(grid):
        _merge(results, stage, _run_stage(stage, grid, results, store, progress, timer))
    with timer.section("record"):
        trajectories = study.trajectories(record, results) if record else None
    with timer.section("dataset"):
        ds = study.to_dataset(grid, results)
        cfg = study.config.to_dict() if hasattr(study.config, "to_dict") else study.config
        ds.attrs.update({"Conventions": CONVENTIONS, "model": study.model, "seed": int(study.seed),
                         "config_yaml": yaml.safe_dump(cfg, sort_keys=False), **provenance(command)})
    if out is not None and jax.process_index() == 0:
        with timer.section("plot"):
            for p in study.plot(ds, out):
                _log(f"figure: {p}")
        with timer.section("write"):  # the file holds every stage's time but its own write
            ds.attrs.update(_timing_attrs(timer, t0))
            write_dataset(ds, out / "results.nc")
            if trajectories is not None:
                save_npz(out / "trajectories.npz", **trajectories)
    ds.attrs.update(_timing_attrs(timer, t0))
    logger.debug("wall time by stage (s, of which compilation):\n%s", "\n".join(
        f"  {k:<24} {v['wall_s']:9.3f}  {v['compile_s']:9.3f}" for k, v in timer.table().items()))
    _barrier("sweep-done")
    return ds


def _timing_attrs(timer: Timer, t0: float) -> dict:
    return {"elapsed_s": float(time.time() - t0), "timing_json": json.dumps(timer.table())}
