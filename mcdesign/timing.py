"""Where a run's wall time goes: seconds per stage, and the part of each stage that JAX spent lowering and
compiling (or loading compiled programs from the persistent cache); tracing is not counted, its events nest.

JAX reports its compile events through ``jax.monitoring``; one listener, registered on import, adds their
durations to the innermost open :class:`Timer` section.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax

__all__ = ["Timer", "process_age_s"]

_OPEN: list["Timer"] = []


_COMPILE_EVENTS = frozenset({"/jax/core/compile/jaxpr_to_mlir_module_duration",
                             "/jax/core/compile/backend_compile_duration",
                             "/jax/compilation_cache/cache_retrieval_time_sec"})


def _on_event(name: str, seconds: float, **_) -> None:
    if _OPEN and name in _COMPILE_EVENTS:
        _OPEN[-1]._compile += seconds


jax.monitoring.register_event_duration_secs_listener(_on_event)


def process_age_s() -> float:
    """Seconds since this process started (Linux; NaN elsewhere): startup and imports before ``main``."""
    try:
        start = Path(f"/proc/{os.getpid()}").stat().st_ctime
    except OSError:
        return float("nan")
    return max(0.0, time.time() - start)


class Timer:
    """Named sections of a run: ``with timer.section("design"): ...``; :meth:`table` gives
    ``{section: {"wall_s": ..., "compile_s": ...}}`` in the order the sections ran."""

    def __init__(self):
        self.sections: dict[str, dict[str, float]] = {}
        self._compile = 0.0

    def section(self, name: str):
        return _Section(self, name)

    def table(self) -> dict[str, dict[str, float]]:
        return {k: {kk: round(vv, 4) for kk, vv in v.items()} for k, v in self.sections.items()}


class _Section:
    def __init__(self, timer: Timer, name: str):
        self.timer, self.name = timer, name

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.c0 = self.timer._compile
        _OPEN.append(self.timer)
        return self

    def __exit__(self, *exc):
        _OPEN.remove(self.timer)
        entry = self.timer.sections.setdefault(self.name, {"wall_s": 0.0, "compile_s": 0.0})
        entry["wall_s"] += time.perf_counter() - self.t0
        entry["compile_s"] += self.timer._compile - self.c0
        return False
