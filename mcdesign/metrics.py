"""Time-history metrics and JSON conversion shared by every model's ``simulate`` summaries."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["settling_time", "last_exit_time", "to_jsonable"]


def settling_time(t: np.ndarray, inside: np.ndarray, t_start: float | None = None) -> float:
    """The first time (s, relative to ``t_start``, default ``t[0]``) from which ``inside`` holds up to the end
    of the record; ``inf`` when the last sample is outside."""
    t, inside = np.asarray(t), np.asarray(inside, bool)
    t_start = t[0] if t_start is None else t_start
    if not inside[-1]:
        return math.inf
    bad = np.nonzero(~inside)[0]
    i = 0 if bad.size == 0 else bad[-1] + 1
    return float(t[i] - t_start)


def last_exit_time(outside: np.ndarray, sample_dt: float) -> np.ndarray:
    """Batched convergence time of records sampled every ``sample_dt`` (s), the time axis last: the time of the
    last sample with ``outside`` true plus one sample period (0 where never outside)."""
    outside = np.asarray(outside, bool)
    n = outside.shape[-1]
    last = np.where(outside.any(-1), n - 1 - np.argmax(outside[..., ::-1], axis=-1), -1)
    return (last + 1) * sample_dt


def to_jsonable(x: Any) -> Any:
    """Nested dicts/lists/arrays/numpy scalars as plain JSON data; non-finite floats become ``None``."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray) or hasattr(x, "__array__") and not np.isscalar(x):
        return to_jsonable(np.asarray(x).tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    return x
