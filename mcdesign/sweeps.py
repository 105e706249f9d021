"""The one sweep driver: a grid of cells, stages evaluated chunk by chunk, checkpoints, resume, sharding over
devices and processes, and one labeled results file, for every model's study.

A model describes its study as a :class:`Study`: the grid axes, the stages to run per chunk of cells, and how
the per-cell arrays become an ``xarray.Dataset``. :func:`run_sweep` does the rest, the same way for every model:

* cells are the row-major (C order) flattening of the grid axes; cell ``i`` has the global index ``i``, which
  is what the studies fold into their random keys, so results do not depend on chunking, devices or resumes;
* each :class:`Stage` runs over its cells in chunks of ``chunk_size`` (padded to a multiple of the local device
  count by repeating the last cell, so every chunk has the same shape and compiles once); its ``compute``
  sees the global cell indices of one chunk and the complete results of the earlier stages;
* with an output folder (locked against a second sweep before anything in it is touched), every finished
  chunk is checkpointed as ``OUT/checkpoints/STAGE_cFIRST_nCOUNT.npz`` (self-describing: stage, cells, config
  hash, format) next to a manifest holding the config hash: rerunning the same command continues where it
  stopped (with any chunk size or device count), a folder holding another config's checkpoints or results is
  refused and ``restart=True`` discards them (and the figures), a damaged checkpoint is recomputed, and the
  results file (attribute ``config_hash``) is written atomically at the end;
* with ``jax.distributed`` initialized, process ``p`` of ``P`` evaluates the chunks ``i`` with ``i % P == p``
  (a shared filesystem is assumed); after a barrier, process 0 gathers them and writes the results.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import inspect
import json
import logging
import os
import platform
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Protocol, Sequence, runtime_checkable

import jax
import numpy as np
import yaml
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import interrupts
from .cf import CONVENTIONS
from .config import ConfigError, OutputError
from .logs import Progress, logger
from .plots import preload
from .results import atomic_write_bytes, load_npz, read_attributes, remove_stale_temporaries, save_npz, write_dataset
from .timing import Timer
from .version import __version__

__all__ = ["Axis", "Grid", "Stage", "Study", "GroupedStudy", "CheckpointStore", "OutputLock", "run_sweep", "shard", "pad_rows",
           "padded_chunk_size", "config_hash", "check_output_folder", "provenance", "git_commit", "package_versions",
           "PROVENANCE_PACKAGES", "check_workload", "memory_bytes", "check_memory", "check_limit", "LIMITS",
           "claim_output_folder"]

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
    it returns arrays with the leading axis ``len(cells)``. A ``compute`` that runs long per chunk may be a
    generator function instead: it yields the fraction of the chunk done so far (a float in (0, 1]) after each
    part of its work, which the driver reports as progress, and returns the arrays. ``select(done) -> cells``
    limits the stage to some cells (default: all); the others get ``fill[name]``, by default a missing value:
    NaN for floats, and NaN for integers too (an integer output of a limited stage, a count, becomes float64, so
    that ``mean``/``sum`` over the cells skip the cells the stage did not run); bools default to False.
    ``block = (lo, hi)`` makes the stage one of several that share the grid (a ``grid:`` sweep's groups): it runs
    only cells ``lo <= i < hi`` (``select`` picks among them), and its outputs outside the block belong to the
    other stages.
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


@runtime_checkable
class GroupedStudy(Study, Protocol):
    """A :class:`Study` of one cell whose first stages can run many studies' cells together (the groups of a
    ``grid:`` sweep, :class:`mcdesign.grids.GridStudy`): ``grouped_stages(studies)`` returns stages over the
    groups' cells (cell ``i`` the one of ``studies[i]``), or None where the studies do not fit one program; then
    ``stages(grid, grouped=True)`` is the rest of each study's stages, and ``grouped_dataset(studies, grid,
    results)`` the Dataset of all the groups (``grid`` their dims), equal to combining each one's ``to_dataset``."""

    def grouped_stages(self, studies: Sequence["GroupedStudy"]) -> Sequence[Stage] | None: ...

    def grouped_dataset(self, studies: Sequence["GroupedStudy"], grid: Grid, results: Arrays): ...

    def stages(self, grid: Grid, *, grouped: bool = False) -> Sequence[Stage]: ...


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
    """An exclusive lock on an output folder: ``OUT/.lock`` holds the host, pid and start time of the sweep
    that writes there, created whole (a hard link of a complete file) so that no other sweep ever reads it
    half-written.

    A second sweep into the folder is refused with an :class:`OutputError` naming the holder; for a holder on
    another host (whose process cannot be checked from here) the message says how to check it and how to break
    the lock (``--break-lock``, or deleting ``OUT/.lock``). A lock whose process is gone (same host), and a lock
    that does not name a host and a positive integer pid (unreadable, not JSON, a JSON list, ``"pid": "abc"``,
    ``-1``), is taken over with a warning; ``break_lock=True`` takes over any lock, with a warning naming its
    holder. On exit the lock is removed if it is still this process's.
    """

    def __init__(self, out: Path, *, break_lock: bool = False):
        self.path = out / ".lock"
        self.break_lock = break_lock
        self.content: bytes | None = None

    def __enter__(self):
        me = {"host": socket.gethostname(), "pid": os.getpid(),
              "started": datetime.now(timezone.utc).isoformat(timespec="seconds")}
        data = json.dumps(me).encode()
        breakable = self.break_lock
        if self.path.is_dir():
            raise OutputError("--out", f"{self.path} is a folder, not a lock file; remove it")
        for _ in range(3):
            if self._create(data):
                self.content = data
                return self
            holder, problem = self._read()
            if breakable:
                breakable = False  # once: a lock taken after ours was broken belongs to a live sweep
                _log(f"breaking the lock {self.path} (--break-lock; it named {self._describe(holder, problem)})",
                     logging.WARNING)
            elif problem is not None:
                _log(f"taking over the lock {self.path}: it is stale ({problem})", logging.WARNING)
            elif self._gone(holder):
                _log(f"taking over the stale lock {self.path} (its process, pid {holder['pid']} on this host, "
                     f"is gone)", logging.WARNING)
            else:
                raise OutputError("--out", self._refusal(holder))
            self.path.unlink(missing_ok=True)
        raise OutputError("--out", f"could not lock {self.path.parent}: other sweeps keep taking its lock")

    def __exit__(self, *exc):
        if self.content is not None:
            try:
                if self.path.read_bytes() == self.content:  # not a lock another sweep took after --break-lock
                    self.path.unlink()
            except OSError:
                pass
            self.content = None
        return False

    def _create(self, data: bytes) -> bool:
        """Create the lock holding ``data``; False if a lock exists."""
        tmp = self.path.with_name(f".lock.{socket.gethostname()}.{os.getpid()}.new")
        try:
            tmp.write_bytes(data)
            try:
                os.link(tmp, self.path)
                return True
            except FileExistsError:
                return False
            except OSError:  # a filesystem without hard links: an exclusive create, then the content
                try:
                    fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
                except FileExistsError:
                    return False
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                return True
        finally:
            tmp.unlink(missing_ok=True)

    def _read(self) -> tuple[dict | None, str | None]:
        """``(holder, None)`` for a well-formed lock, ``(None or what was read, why it is malformed)`` else."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return None, "it vanished while being read"
        except (OSError, UnicodeDecodeError) as e:
            return None, f"unreadable: {type(e).__name__}"
        try:
            holder = json.loads(text)
        except ValueError:
            return None, f"not JSON: {text[:40]!r}"
        if not isinstance(holder, dict):
            return None, f"a JSON {type(holder).__name__}, not a mapping"
        pid, host = holder.get("pid"), holder.get("host")
        if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
            return holder, f"its pid {pid!r} is not a positive integer"
        if not isinstance(host, str) or not host:
            return holder, f"its host {host!r} is not a host name"
        return holder, None

    @staticmethod
    def _gone(holder: dict) -> bool:
        """True when the holder ran on this host and its process no longer exists."""
        if holder["host"] != socket.gethostname():
            return False  # another host's process cannot be checked from here: assume it runs
        try:
            os.kill(holder["pid"], 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False  # another user's live process
        except (OverflowError, OSError):
            return True  # a pid no process can have
        return False

    @staticmethod
    def _describe(holder: dict | None, problem: str | None) -> str:
        if problem is not None or holder is None:
            return f"nothing valid: {problem or 'no holder'}"
        return f"pid {holder['pid']} on {holder['host']}, started {holder.get('started', 'at an unknown time')}"

    def _refusal(self, holder: dict) -> str:
        folder, pid, host = self.path.parent, holder["pid"], holder["host"]
        since = f", started {holder['started']}" if holder.get("started") else ""
        if host == socket.gethostname():
            return (f"{folder} is in use by another sweep (pid {pid} on {host}{since}); wait for it to finish, "
                    f"or use another --out")
        return (f"{folder} is locked by a sweep on another host (pid {pid} on {host}{since}); if it no longer "
                f"runs (check: ssh {host} ps -p {pid}), rerun with --break-lock or delete {self.path}")


OUTPUT_ENTRIES = {"results.nc": "file", "trajectories.npz": "file", ".lock": "file", "checkpoints": "folder"}
"""What a sweep keeps in its output folder, and of which type."""

OUTPUT_FILE_SUFFIXES = (".png", ".svg", ".json", ".npz", ".nc")
"""Suffixes of what every command writes as files (figures, summaries, arrays): a folder named so is in the way."""


def check_output_folder(out: str | Path, field: str = "--out", entries: Mapping[str, str] = OUTPUT_ENTRIES) -> Path:
    """The output folder ``out``, created; refused (a :class:`ConfigError` naming ``field``), before any work,
    when it is empty, too long, a file, cannot be created, is not writable (a probe file is created there, so a
    read-only mount is found too), or holds one of ``entries`` (name -> ``"file"`` or ``"folder"``) of the
    other type or a folder named like a file that the commands write (:data:`OUTPUT_FILE_SUFFIXES`)."""
    if str(out) == "":
        raise ConfigError(field, "must name a folder, got ''")
    out = Path(out)
    try:
        if out.exists() and not out.is_dir():
            raise ConfigError(field, f"{out} is a file, not a folder")
        out.mkdir(parents=True, exist_ok=True)
        for name, kind in entries.items():
            p = out / name
            if p.exists() and p.is_dir() != (kind == "folder"):
                raise ConfigError(field, f"{p} is a {'folder' if p.is_dir() else 'file'}, where the output needs "
                                  f"a {kind}; move it away")
        in_the_way = sorted(p for p in out.iterdir() if p.suffix in OUTPUT_FILE_SUFFIXES and p.is_dir())
        if in_the_way:
            raise ConfigError(field, f"{in_the_way[0]} is a folder, where the output writes a file; move it away")
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise ConfigError(field, f"cannot write into {out} ({e.strerror or type(e).__name__})") from None
    return out


FIGURE_SUFFIXES = (".png", ".svg")
"""The files of an output folder's top level that ``--restart`` discards as figures (what
:func:`mcdesign.plots.save_figure` writes)."""


def _sweep_outputs(out: Path) -> list[Path]:
    """What a sweep (and ``mcdesign plot``) wrote into ``out``: checkpoints, results, trajectories, figures."""
    named = [out / n for n in ("checkpoints", "results.nc", "trajectories.npz")]
    figures = sorted(p for p in out.iterdir() if p.suffix in FIGURE_SUFFIXES and not p.is_dir())
    return [p for p in named if p.exists() or p.is_symlink()] + figures


def _other_config(out: Path, chash: str) -> tuple[str, str] | None:
    """``(what, its config hash)`` when ``out`` holds checkpoints or results of a config other than ``chash``."""
    manifest = out / "checkpoints" / "manifest.json"
    try:
        old = json.loads(manifest.read_text()).get("config_hash")
    except (OSError, ValueError, AttributeError):
        old = None  # missing or damaged: CheckpointStore discards its checkpoints with a warning
    if old is not None and old != chash:
        return "checkpoints", str(old)
    results = out / "results.nc"
    if results.exists():
        try:
            old = read_attributes(results).get("config_hash")
        except ConfigError:
            return "results.nc (unreadable)", "unknown"
        if old != chash:
            return "results", str(old or "unknown")
    return None


def claim_output_folder(out: Path, chash: str, restart: bool) -> None:
    """Make a locked output folder ready for the sweep of config hash ``chash`` (process 0, holding the
    :class:`OutputLock`): remove the temporaries killed writes left; refuse a folder that holds the checkpoints
    or results of another config (an :class:`OutputError` naming both config hashes), unless ``restart``;
    with ``restart``, delete its checkpoints, results, trajectories and figures, with a warning listing them,
    so that nothing of an earlier run remains next to the new results."""
    remove_stale_temporaries(out)
    if restart:
        gone = []
        for p in _sweep_outputs(out):
            folder = p.is_dir() and not p.is_symlink()
            shutil.rmtree(p) if folder else p.unlink()
            gone.append(p.name + ("/" if folder else ""))
        if gone:
            _log(f"--restart: discarded {', '.join(gone)} in {out}", logging.WARNING)
        return
    other = _other_config(out, chash)
    if other is not None:
        what, old = other
        raise OutputError("--out", f"{out} holds the {what} of another config or mcdesign version (config hash "
                          f"{old}; this run: {chash}); rerun with --restart to discard them, or use another "
                          f"--out")


class CheckpointStore:
    """Per-chunk results of one sweep: files under ``OUT/checkpoints`` or, without ``out``, memory.

    A checkpoint ``STAGE_cFIRST_nCOUNT.npz`` holds the chunk's arrays and describes itself: stage, global cell
    indices, config hash and format version, all verified on load. A file that does not verify (truncated,
    another config's, another stage's) is reported by name and its cells are computed again. Checkpoints are
    keyed by cells, not by chunk positions, so a sweep resumed with another chunk size or device count reuses
    every cell already done. The folder's manifest holds the config hash: checkpoints without a readable
    manifest are discarded with a warning; a folder of another config is refused before (see
    :func:`claim_output_folder`).
    """

    def __init__(self, out: Path | None, chash: str):
        self.dir = None if out is None else out / "checkpoints"
        self.hash = chash
        self.memory: dict[tuple[str, int], dict] = {}
        if self.dir is None:
            return
        manifest = self.dir / "manifest.json"
        if jax.process_index() == 0:
            if self.dir.exists():
                try:
                    old, why = json.loads(manifest.read_text()).get("config_hash"), "a manifest without a hash"
                except FileNotFoundError:
                    old, why = None, "no valid manifest"
                except (OSError, ValueError, AttributeError):
                    old, why = None, "unreadable manifest"
                if old is not None and old != self.hash:
                    raise OutputError("--out", f"{self.dir} holds the checkpoints of another config (config hash "
                                      f"{old}; this run: {self.hash}); rerun with --restart to discard them")
                if old is None:
                    if any(self.dir.glob("*.npz")):
                        _log(f"discarding checkpoints in {self.dir} ({why})", logging.WARNING)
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

    def load_stage(self, stage: str) -> list[dict]:
        """Every verified checkpoint of ``stage``: one record (a row of arrays per global cell index) per file."""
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
    held, _ = _checkpointed_rows(store.load_stage(stage.name))
    _barrier(f"stage-{stage.name}-listed")
    todo_cells = cells[~np.isin(cells, held)]
    if todo_cells.size < cells.size:
        _log(f"{stage.name}: resuming, {cells.size - todo_cells.size}/{cells.size} cells already done")
    n_chunks = int(np.ceil(todo_cells.size / chunk))
    pid, nproc = jax.process_index(), jax.process_count()
    mine = [i for i in range(n_chunks) if i % nproc == pid]
    bar = Progress(sum(min(chunk, todo_cells.size - i * chunk) for i in mine), stage.label, stage.unit,
                   enabled=progress and pid == 0)
    for i in mine:
        interrupts.check()  # a signal whose exception was swallowed ends the sweep before the next chunk
        part = todo_cells[i * chunk:(i + 1) * chunk]
        shown = [0.0]  # the cells of this chunk reported so far

        def report(fraction: float, size=part.size, shown=shown) -> None:
            bar.update(size * fraction - shown[0])
            shown[0] = max(shown[0], size * fraction)

        res = jax.device_get(_evaluate(stage.compute, pad_rows(part, chunk), done, report))  # one transfer
        with timer.section("checkpoint"):
            store.save(stage.name, part, {k: np.asarray(v)[: part.size] for k, v in res.items()})
        report(1.0)
    bar.close()
    _barrier(f"stage-{stage.name}")
    with timer.section("gather"):
        return _gather(stage, grid, cells, store)


def _evaluate(compute, cells: np.ndarray, done: Arrays, report: Callable[[float], None]) -> Arrays:
    """``compute(cells, done)``'s arrays; a generator's yields (fractions of the chunk done) go to ``report``."""
    out = compute(cells, done)
    if not inspect.isgenerator(out):
        return out
    while True:
        try:
            fraction = next(out)
        except StopIteration as stop:
            return stop.value
        report(min(1.0, float(fraction)))  # type: ignore[arg-type]  # the generator yields floats


def _checkpointed_rows(records: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    """``(cells, rows)``: the distinct global cells that ``records`` (checkpoints, in load order) hold, sorted,
    and for each the row of the records' concatenation that holds it (the last record holding a cell wins)."""
    if not records:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    held = np.concatenate([np.asarray(r["_cells"], np.int64) for r in records])
    last_first, first_of_reversed = np.unique(held[::-1], return_index=True)
    return last_first, held.size - 1 - first_of_reversed


def _gather(stage, grid, cells, store) -> dict:
    """The per-cell arrays of ``stage`` over the grid, from its checkpoints: ``cells`` (the stage's) in place,
    the other cells filled (a limited stage) or zero (a block's stage, overwritten by the other blocks).
    Vectorized: one concatenation and one take per output, whatever the number of cells."""
    records = store.load_stage(stage.name)
    held, rows = _checkpointed_rows(records)
    where = np.minimum(np.searchsorted(held, cells), max(held.size - 1, 0))
    found = held[where] == cells if held.size else np.zeros(cells.size, bool)
    if not found.all():
        missing = cells[~found]
        raise RuntimeError(f"stage {stage.name}: {missing.size} cells have no checkpoint after the stage "
                           f"(first: {int(missing[0])})")
    take = rows[where]
    out = {}
    for k in (k for k in records[0] if not k.startswith("_")):
        got = np.concatenate([r[k] for r in records])[take] if len(records) > 1 else records[0][k][take]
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

LIMITS = {"cells": 10_000_000, "vehicle_steps": 10**13, "steps": 10**9}
"""Sanity limits of one run (above them ``force`` is needed): grid cells, vehicle-steps (simulated vehicles x
integration steps, summed over the cells), and integration steps of one vehicle (duration x rate x substeps)."""

VEHICLE_STEPS_PER_S = 2e7
"""A rough throughput of the closed-loop engine per device [vehicle-steps/s] (CPU core order), for the ETA."""

LONG_RUN_S = 3600.0
"""Runs estimated longer than this [s] are announced with a warning and their ETA."""

RESULT_OVERHEAD = 8
"""Bytes held while a sweep gathers, labels and writes its results, per byte of per-cell results: the loaded
checkpoints, the index of cells, the stacked arrays, the Dataset and the netCDF buffers (measured 2026-12-18 on
CPU: a sweep of 16 float64 variables peaked at 356 MiB for 1e5 cells and 1051 MiB for 1e6, about 6 bytes held
per byte of results)."""

MEMORY_FRACTION = 0.8
"""The share of :func:`memory_bytes` one run may plan to use."""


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


def check_memory(need: float, field: str, what: str) -> None:
    """Refuse (a :class:`ConfigError` naming ``field``) a working set of ``need`` bytes, described by ``what``
    (``"one chunk"``), that is larger than :data:`MEMORY_FRACTION` of :func:`memory_bytes`."""
    mem, where = memory_bytes()
    if mem is not None and need > MEMORY_FRACTION * mem:
        raise ConfigError(field, f"{what} would need about {_gib(need)}, more than the {_gib(mem)} of {where} "
                          f"allows; change this value to make the run smaller")


def check_limit(key: str, n: float, field: str, *, force: bool = False, forceable: bool = True) -> None:
    """Refuse ``n`` above the sanity limit ``LIMITS[key]`` (a :class:`ConfigError` naming ``field``) unless
    ``force``; ``forceable``: the command offers ``--force`` (the message says so)."""
    limit = LIMITS[key]
    if n > limit and not force:
        hint = "; check the config, or pass --force (force=True) for a deliberately large run" if forceable else ""
        raise ConfigError(field, f"{key.replace('_', '-')} {float(n):.3g} exceed the sanity limit "
                          f"{float(limit):.3g}{hint}")


def check_workload(study: Study, grid: Grid, *, force: bool = False, record: int = 0) -> dict:
    """Refuse a sweep that cannot or should not run, before any stage; return its workload.

    ``study.workload(grid)`` (optional) gives ``cells``, ``vehicle_steps`` (vehicles x integration steps over
    every cell), ``steps`` (integration steps of one vehicle), ``bytes_per_cell_run`` (the working set of one
    cell's vehicles) [B], ``bytes_per_chunk`` (the largest working set of one chunk) [B], ``bytes_per_cell``
    (the per-cell results) [B], ``bytes_per_record`` (one recorded closed loop of ``--record``) [B] and
    ``fields`` (which config field sets each of them). In this order: more than :data:`LIMITS` steps is a
    :class:`ConfigError` naming its field unless ``force``; one cell's vehicles, then a chunk, larger than the
    memory of :func:`memory_bytes` one; more than :data:`LIMITS` cells or vehicle-steps one unless ``force``;
    gathered results (``bytes_per_cell`` x cells x :data:`RESULT_OVERHEAD`) or ``record`` recorded loops
    larger than the memory one. A run estimated longer than :data:`LONG_RUN_S` at
    :data:`VEHICLE_STEPS_PER_S` per device logs a warning with its ETA.
    """
    workload = getattr(study, "workload", None)  # optional: a study without it is sized by its cells
    w = dict(workload(grid)) if callable(workload) else {}
    w.setdefault("cells", grid.n)
    fields = {"cells": "grid", "vehicle_steps": "montecarlo", "steps": "montecarlo", "bytes_per_chunk": "chunk_size",
              "bytes_per_cell_run": "montecarlo",
              "bytes_per_cell": "grid", **w.pop("fields", {}), "bytes_per_record": "--record"}
    if w.get("steps") is not None:  # a horizon out of range first: it also sizes the chunk
        check_limit("steps", w["steps"], fields["steps"], force=force)
    if w.get("bytes_per_cell_run") is not None:
        check_memory(w["bytes_per_cell_run"], fields["bytes_per_cell_run"], "the vehicles of one cell")
    if w.get("bytes_per_chunk") is not None:
        check_memory(w["bytes_per_chunk"], fields["bytes_per_chunk"], "one chunk")
    for key in ("cells", "vehicle_steps"):
        if w.get(key) is not None:
            check_limit(key, w[key], fields[key], force=force)
    check_memory(w["cells"] * w.get("bytes_per_cell", 64) * RESULT_OVERHEAD, fields["bytes_per_cell"],
                 f"gathering the results of {w['cells']} cells")
    if record:
        check_memory(record * w.get("bytes_per_record", 0), "--record", f"recording {record} closed loops")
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
              progress: bool = True, timer: Timer | None = None, force: bool = False, break_lock: bool = False,
              command: str | None = None):
    """Evaluate every cell of ``study`` and return its ``xarray.Dataset``.

    With ``out``: the folder is checked and locked first (one sweep per folder, ``--restart`` included; nothing
    in it is touched before; ``break_lock`` takes over any lock), checkpoints go to ``OUT/checkpoints``
    (rerunning continues; a folder holding another config's work is refused, ``restart`` discards it, see
    :func:`claim_output_folder`), the results to ``OUT/results.nc``
    (atomically), recorded trajectories (``record`` > 0) to ``OUT/trajectories.npz``, and then the study's
    figures next to them (whose libraries load in a background thread while the stages compute,
    :func:`mcdesign.plots.preload`). Without ``out`` nothing is written. The seconds of each stage (and the compilation inside
    it) go to the attribute ``timing_json`` (``timer`` may hold sections timed before, e.g. config loading).
    Before any stage, :func:`check_workload` refuses a chunk that cannot fit in memory and, unless ``force``,
    runs beyond :data:`LIMITS`. ``command``: what made the run, for the provenance (:func:`provenance`).
    """
    timer = Timer() if timer is None else timer
    if record < 0:
        raise ConfigError("--record", f"must be a non-negative number of trajectories, got {record}")
    if out is None:
        return _sweep(study, None, restart, record, progress, timer, force, command)
    if jax.process_index() == 0:
        out = check_output_folder(out)
        with OutputLock(out, break_lock=break_lock):
            return _sweep(study, out, restart, record, progress, timer, force, command)
    return _sweep(study, Path(out), restart, record, progress, timer, force, command)


def _preloading_figures() -> threading.Thread:
    """:func:`mcdesign.plots.preload` in a daemon thread (started): while the stages compute (the GIL released
    in XLA), the figures' libraries load off the critical path. Join it before drawing; its errors are ignored
    (the figures report their own)."""
    def run():
        try:
            preload()
        except Exception:  # noqa: BLE001 - a failed preload only means the figures load it themselves
            pass

    thread = threading.Thread(target=run, name="mcdesign-preload-figures", daemon=True)
    thread.start()
    return thread


def _sweep(study: Study, out: Path | None, restart: bool, record: int, progress: bool, timer: Timer,
           force: bool = False, command: str | None = None):
    t0 = time.time()
    grid = Grid(study.axes())
    check_workload(study, grid, force=force, record=record)
    figures = _preloading_figures() if out is not None and jax.process_index() == 0 else None
    chash = config_hash(study.config)
    if out is not None and jax.process_index() == 0:
        claim_output_folder(out, chash, restart)
    store = CheckpointStore(out, chash)
    results: dict[str, np.ndarray] = {}
    for stage in study.stages(grid):
        _merge(results, stage, _run_stage(stage, grid, results, store, progress, timer))
    with timer.section("record"):
        trajectories = study.trajectories(record, results) if record else None
    with timer.section("dataset"):
        ds = study.to_dataset(grid, results)
        cfg = study.config.to_dict() if hasattr(study.config, "to_dict") else study.config
        ds.attrs.update({"Conventions": CONVENTIONS, "model": study.model, "seed": int(study.seed),
                         "config_hash": chash,
                         "config_yaml": yaml.safe_dump(cfg, sort_keys=False), **provenance(command)})
    if out is not None and jax.process_index() == 0:
        # results first: a figure that fails to draw never loses them (the file holds every stage's time but
        # its own write and the figures')
        with timer.section("write"):
            ds.attrs.update(_timing_attrs(timer, t0))
            write_dataset(ds, out / "results.nc")
            if trajectories is not None:
                save_npz(out / "trajectories.npz", **trajectories)
        with timer.section("plot"):
            if figures is not None:
                figures.join()
            for p in study.plot(ds, out):
                _log(f"figure: {p}")
    ds.attrs.update(_timing_attrs(timer, t0))
    logger.debug("wall time by stage (s, of which compilation):\n%s", "\n".join(
        f"  {k:<24} {v['wall_s']:9.3f}  {v['compile_s']:9.3f}" for k, v in timer.table().items()))
    _barrier("sweep-done")
    return ds


def _timing_attrs(timer: Timer, t0: float) -> dict:
    return {"elapsed_s": float(time.time() - t0), "timing_json": json.dumps(timer.table())}
