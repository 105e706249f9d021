"""Results storage: labeled grids as netCDF files that ``xarray.open_dataset`` opens directly.

Files are written atomically (a temporary file in the same folder, fsynced, then ``os.replace``), so a killed
process leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["atomic_write_bytes", "write_dataset", "read_dataset", "save_npz", "load_npz"]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _netcdf_safe(ds):
    """netCDF3 (scipy engine) has no bool/int64/nested attributes: convert them losslessly where possible."""
    ds = ds.copy()
    for name, var in list(ds.variables.items()):
        if var.dtype == bool:
            ds[name] = var.astype(np.int8)
            ds[name].attrs["dtype"] = "bool"
        elif var.dtype == np.int64:
            ds[name] = var.astype(np.int32)
    for key, value in list(ds.attrs.items()):
        if not isinstance(value, (str, int, float, np.integer, np.floating)):
            ds.attrs[key] = json.dumps(value, default=str)
        elif isinstance(value, bool):
            ds.attrs[key] = int(value)
    return ds


def write_dataset(ds, path: str | os.PathLike) -> None:
    """Write an ``xarray.Dataset`` atomically as netCDF (bools stored as int8 with attribute dtype=bool)."""
    data = _netcdf_safe(ds).to_netcdf(None, engine="scipy")
    atomic_write_bytes(path, bytes(data))


def read_dataset(path: str | os.PathLike):
    """Open a results file written by :func:`write_dataset` (restores bool variables)."""
    ds = xr.open_dataset(path, engine="scipy").load()
    for name, var in list(ds.variables.items()):
        if var.attrs.get("dtype") == "bool":
            ds[name] = var.astype(bool)
    return ds


def save_npz(path: str | os.PathLike, **arrays) -> None:
    """Atomically save arrays (checkpoints)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_npz(path: str | os.PathLike) -> dict:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}
