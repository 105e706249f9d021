"""The one sweep driver: a grid of cells, stages evaluated chunk by chunk, checkpoints, resume, sharding over
devices and processes, and one labeled results file, for every model's study.

A model describes its study as a :class:`Study`: the grid axes, the stages to run per chunk of cells, and how
the per-cell arrays become an ``xarray.Dataset``. :func:`run_sweep` does the rest, the same way for every model:

* cells are the row-major (C order) flattening of the grid axes; cell ``i`` has the global index ``i``, which
  is what the studies fold into their random keys, so results do not depend on chunking, devices or resumes;
* each :class:`Stage` runs over its cells in chunks of ``chunk_size`` (padded to a multiple of the local device
  count by repeating the last cell, so every chunk has the same shape and compiles once); its ``compute``
  sees the global cell indices of one chunk and the complete results of the earlier stages;
* with an output folder, every finished chunk is checkpointed as ``OUT/checkpoints/STAGE_NNNNN.npz`` next to a
  manifest holding the config hash: rerunning the same command continues where it stopped, a changed config or
  ``restart=True`` discards the checkpoints, and the results file is written atomically at the end;
* with ``jax.distributed`` initialized, process ``p`` of ``P`` evaluates the chunks ``i`` with ``i % P == p``
  (a shared filesystem is assumed); after a barrier, process 0 gathers them and writes the results.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Protocol, Sequence, runtime_checkable

import jax
import numpy as np
import yaml
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from .version import __version__
from .results import atomic_write_bytes, load_npz, save_npz, write_dataset

__all__ = ["Axis", "Grid", "Stage", "Study", "CheckpointStore", "run_sweep", "shard", "pad_rows", "padded_chunk_size",
           "config_hash"]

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
    cells (default: all); the others get ``fill[name]`` (default by dtype: NaN, -1, False).
    """

    name: str
    label: str
    chunk_size: int
    compute: Callable[[np.ndarray, Arrays], Arrays]
    select: Callable[[Arrays], np.ndarray] | None = None
    fill: Mapping[str, Any] = {}
    unit: str = "cell"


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


def _log(msg: str) -> None:
    if jax.process_index() == 0:
        print(f"mcdesign: {msg}", file=sys.stderr)


# ------------------------------------------------------------------------------------------------------------
# checkpoints
# ------------------------------------------------------------------------------------------------------------

def config_hash(config: Any) -> str:
    """A short hash of a config (a ConfigModel or plain data) and the package version."""
    data = config.to_dict() if hasattr(config, "to_dict") else config
    text = json.dumps({"config": data, "version": __version__}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class CheckpointStore:
    """Per-chunk results of one sweep: files under ``OUT/checkpoints`` or, without ``out``, memory."""

    def __init__(self, out: Path | None, chash: str, restart: bool):
        self.dir = None if out is None else out / "checkpoints"
        self.memory: dict[str, dict] = {}
        if self.dir is None:
            return
        manifest = self.dir / "manifest.json"
        if jax.process_index() == 0 and manifest.exists():
            try:
                old = json.loads(manifest.read_text()).get("config_hash")
            except (OSError, ValueError):
                old = None
            if restart or old != chash:
                why = "--restart given" if restart else "the config changed"
                _log(f"discarding checkpoints in {self.dir} ({why})")
                shutil.rmtree(self.dir)
        _barrier("checkpoints-clean")
        if jax.process_index() == 0 and not manifest.exists():
            atomic_write_bytes(manifest, json.dumps({"config_hash": chash, "version": __version__}).encode())
        _barrier("checkpoints-manifest")

    def _path(self, stage: str, i: int) -> Path:
        return self.dir / f"{stage}_{i:05d}.npz"

    def has(self, stage: str, i: int) -> bool:
        return (stage, i) in self.memory if self.dir is None else self._path(stage, i).exists()

    def save(self, stage: str, i: int, arrays: Arrays) -> None:
        if self.dir is None:
            self.memory[(stage, i)] = dict(arrays)
        else:
            save_npz(self._path(stage, i), **arrays)

    def load(self, stage: str, i: int) -> dict:
        return self.memory[(stage, i)] if self.dir is None else load_npz(self._path(stage, i))


def _default_fill(a: np.ndarray):
    if a.dtype == bool:
        return False
    if np.issubdtype(a.dtype, np.integer):
        return -1
    return np.nan


def _run_stage(stage: Stage, grid: Grid, done: Arrays, store: CheckpointStore, progress: bool) -> dict:
    cells = np.arange(grid.n) if stage.select is None else np.asarray(stage.select(done), dtype=np.int64)
    if cells.size == 0:
        return {}
    chunk = padded_chunk_size(max(1, min(stage.chunk_size, cells.size)))
    n_chunks = int(np.ceil(cells.size / chunk))
    pid, nproc = jax.process_index(), jax.process_count()
    mine = [i for i in range(n_chunks) if i % nproc == pid]
    todo = [i for i in mine if not store.has(stage.name, i)]
    if len(todo) < len(mine):
        _log(f"{stage.name}: resuming, {len(mine) - len(todo)}/{len(mine)} chunks already done")
    bar = tqdm(total=sum(min(chunk, cells.size - i * chunk) for i in todo), desc=stage.label, unit=stage.unit,
               disable=not progress or pid != 0 or not todo, dynamic_ncols=True, mininterval=0.5)
    for i in todo:
        part = cells[i * chunk:(i + 1) * chunk]
        res = stage.compute(pad_rows(part, chunk), done)
        store.save(stage.name, i, {k: np.asarray(v)[: part.size] for k, v in res.items()})
        bar.update(part.size)
    bar.close()
    _barrier(f"stage-{stage.name}")
    parts = [store.load(stage.name, i) for i in range(n_chunks)]
    out = {}
    for k in parts[0]:
        got = np.concatenate([p[k] for p in parts], axis=0)
        if stage.select is None:
            out[k] = got
            continue
        fill = stage.fill.get(k, _default_fill(got))
        full = np.full((grid.n,) + got.shape[1:], fill, dtype=got.dtype)
        full[cells] = got
        out[k] = full
    return out


# ------------------------------------------------------------------------------------------------------------
# the sweep
# ------------------------------------------------------------------------------------------------------------

def run_sweep(study: Study, out: str | Path | None = None, *, restart: bool = False, record: int = 0,
              progress: bool = True):
    """Evaluate every cell of ``study`` and return its ``xarray.Dataset``.

    With ``out``, checkpoints go to ``OUT/checkpoints`` (rerunning continues; ``restart`` discards them), the
    results to ``OUT/results.nc`` (atomically), recorded trajectories (``record`` > 0) to
    ``OUT/trajectories.npz``, and the study's figures next to them. Without ``out`` nothing is written.
    """
    t0 = time.time()
    out = None if out is None else Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    grid = Grid(study.axes())
    store = CheckpointStore(out, config_hash(study.config), restart)
    results: dict[str, np.ndarray] = {}
    for stage in study.stages(grid):
        results.update(_run_stage(stage, grid, results, store, progress))
    trajectories = study.trajectories(record, results) if record else None
    ds = study.to_dataset(grid, results)
    cfg = study.config.to_dict() if hasattr(study.config, "to_dict") else study.config
    ds.attrs.update({"model": study.model, "mcdesign_version": __version__, "seed": int(study.seed),
                     "config_yaml": yaml.safe_dump(cfg, sort_keys=False), "elapsed_s": float(time.time() - t0)})
    if out is not None and jax.process_index() == 0:
        write_dataset(ds, out / "results.nc")
        if trajectories is not None:
            save_npz(out / "trajectories.npz", **trajectories)
        for p in study.plot(ds, out):
            _log(f"figure: {p}")
    _barrier("sweep-done")
    return ds
