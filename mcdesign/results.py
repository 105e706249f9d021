"""Results storage: labeled grids as compressed netCDF4 files that ``xarray.open_dataset`` opens directly, and
atomic small files (checkpoints, manifests, summaries).

Every file is written atomically: a temporary file in the same folder (named ``.NAME.*.tmp``), fsynced, then
``os.replace``, so a killed process leaves either the old file or the new one, never half of one; a temporary
file left by a killed process is removed by :func:`remove_stale_temporaries` (in a sweep's folder only by the
sweep that holds its lock: another process's temporary may be a write in progress). Files get the permissions the
umask allows (0644 under umask 022), like any file the user creates, so collaborators on a shared filesystem can
read them.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Hashable, Literal

import numpy as np
import xarray as xr

from .config import ResultsError

__all__ = ["atomic_write_bytes", "write_dataset", "read_dataset", "save_npz", "load_npz",
           "remove_stale_temporaries", "read_attributes", "NETCDF_ENGINE"]

NETCDF_ENGINE: Literal["h5netcdf"] = "h5netcdf"  # netCDF4/HDF5 with zlib compression (the 0.001 m grids are large)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, with the permissions the umask gives a new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the ``.NAME.*.tmp`` files that a killed :func:`atomic_write_bytes` left in ``folder``. Only a
    process that owns the folder may call it (a sweep holding the folder's lock): a temporary of a live writer
    is indistinguishable from a stale one."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stale = [p for p in folder.glob(".*.tmp") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def _netcdf_safe(ds: xr.Dataset) -> xr.Dataset:
    """netCDF has no bool variables or nested attributes: bools become int8 (attribute ``dtype = "bool"``),
    nested attributes JSON text."""
    ds = ds.copy()
    for name, var in list(ds.variables.items()):
        if var.dtype == bool:
            ds[name] = var.astype(np.int8)
            ds[name].attrs["dtype"] = "bool"
    for key, value in list(ds.attrs.items()):
        if isinstance(value, bool):
            ds.attrs[key] = int(value)
        elif not isinstance(value, (str, int, float, np.integer, np.floating)):
            ds.attrs[key] = json.dumps(value, default=str)
    return ds


def _encoding(ds: xr.Dataset) -> dict:
    """Per-variable netCDF encoding: data variables zlib-compressed at level 1 after HDF5's byte shuffle (the
    standard netCDF-4 filters; smaller and faster to write than level 4 without the shuffle, see the wall
    breakdown in benchmarks/RESULTS.md); coordinate variables (1-D, named like their dim) without
    ``_FillValue`` (CF-1.10 2.5.1); strings as CF character arrays (``char``, CF-1.10 2.2), which every netCDF
    reader and checker handles, unlike netCDF-4 variable-length strings. Float data variables keep xarray's
    ``_FillValue = NaN``, which marks missing values (cells a stage did not run)."""
    encoding: dict[Hashable, dict] = {}
    for name, v in ds.variables.items():
        enc: dict = {}
        if name in ds.data_vars and v.ndim > 0:
            enc.update(zlib=True, complevel=1, shuffle=True)
        if v.dims == (name,):
            enc["_FillValue"] = None
        if v.dtype.kind in "US":
            enc["dtype"] = "S1"
        if enc:
            encoding[name] = enc
    return encoding


def write_dataset(ds: xr.Dataset, path: str | os.PathLike) -> None:
    """Write an ``xarray.Dataset`` atomically as compressed netCDF4 (bools stored as int8, attribute
    ``dtype = "bool"``; encoding of :func:`_encoding`); it opens with a plain ``xarray.open_dataset(path)``."""
    safe = _netcdf_safe(ds)
    data = safe.to_netcdf(None, engine=NETCDF_ENGINE, encoding=_encoding(safe))
    atomic_write_bytes(path, bytes(data))


def read_dataset(path: str | os.PathLike) -> xr.Dataset:
    """Open a results file written by :func:`write_dataset` (bool variables restored). A missing, empty or
    corrupt file is a :class:`mcdesign.config.ResultsError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise ResultsError(str(path), "no such results file")
    try:
        ds = xr.open_dataset(path).load()
    except Exception as e:  # noqa: BLE001 - whatever the netCDF backends raise for a damaged file
        raise ResultsError(str(path), f"not a readable results file ({type(e).__name__})") from None
    for name, var in list(ds.variables.items()):
        if var.attrs.get("dtype") == "bool":
            ds[name] = var.astype(bool)
            ds[name].attrs.pop("dtype", None)
    return ds


def read_attributes(path: str | os.PathLike) -> dict:
    """The global attributes of a results file, without reading its variables; a :class:`ResultsError`
    naming the file when it cannot be opened."""
    try:
        with xr.open_dataset(path, engine=NETCDF_ENGINE) as ds:
            return dict(ds.attrs)
    except Exception as e:  # noqa: BLE001 - whatever the netCDF backends raise for a damaged file
        raise ResultsError(str(path), f"not a readable results file ({type(e).__name__})") from None


def save_npz(path: str | os.PathLike, **arrays) -> None:
    """Atomically save arrays (checkpoints)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_npz(path: str | os.PathLike) -> dict:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}
