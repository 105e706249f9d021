"""Where a run's wall time goes: seconds per stage, and the part of each stage that JAX spent lowering and
compiling (or loading compiled programs from the persistent cache); tracing is not counted.

JAX reports its compile events through ``jax.monitoring`` as durations when they end; one listener, registered on
import, records each as the interval ``[end - duration, end]`` of the innermost open :class:`Timer` section. The
events can nest (a cache lookup inside a compile, the lowering of an exported program inside the lowering of its
call), so a section's compile time is the length of the union of its intervals, never more than its wall time.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax

__all__ = ["Timer", "process_age_s", "device_peak_bytes"]

_OPEN: list["Timer"] = []


_COMPILE_EVENTS = frozenset({"/jax/core/compile/jaxpr_to_mlir_module_duration",
                             "/jax/core/compile/backend_compile_duration",
                             "/jax/compilation_cache/cache_retrieval_time_sec"})


def _on_event(event: str, duration_secs: float, **_: str | int) -> None:
    if _OPEN and event in _COMPILE_EVENTS:
        end = time.perf_counter()
        _OPEN[-1]._intervals.append((end - duration_secs, end))


def _union_length(intervals: list[tuple[float, float]]) -> float:
    total, reach = 0.0, float("-inf")
    for start, end in sorted(intervals):
        if end > reach:
            total += end - max(start, reach)
            reach = end
    return total


jax.monitoring.register_event_duration_secs_listener(_on_event)


def process_age_s(pid: int | str = "self") -> float:
    """Seconds since the process ``pid`` (default: this one) started: for this process, its startup and imports
    before ``main``. Linux: the start time in ``/proc/PID/stat`` (field 22, clock ticks since boot) against
    ``/proc/uptime``, 10 ms resolution (the ctime of ``/proc/PID`` is not the start: it is set when the entry is
    first looked up). NaN where they cannot be read."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22 of stat(5); fields[0] is field 3
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return float("nan")
    return max(0.0, uptime - started)


def device_peak_bytes() -> int | None:
    """The first device's peak memory in use so far [B] (``memory_stats()["peak_bytes_in_use"]``: GPUs; ``None``
    where the backend keeps no statistics, as on CPUs)."""
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - backends without memory statistics raise various errors
        return None
    peak = stats.get("peak_bytes_in_use")
    return int(peak) if peak is not None else None


class Timer:
    """Named sections of a run: ``with timer.section("design"): ...``; :meth:`table` gives
    ``{section: {"wall_s": ..., "compile_s": ..., "peak_bytes": ...}}`` in the order the sections ran.
    ``peak_bytes`` (on devices that report it) is the device's peak memory in use since the process started, read
    when the section ends: the first section whose value reaches the run's maximum is the one that needed it."""

    def __init__(self):
        self.sections: dict[str, dict[str, float]] = {}
        self._intervals: list[tuple[float, float]] = []

    def section(self, name: str):
        return _Section(self, name)

    def table(self) -> dict[str, dict[str, float]]:
        return {k: {kk: round(vv, 4) for kk, vv in v.items()} for k, v in self.sections.items()}


class _Section:
    def __init__(self, timer: Timer, name: str):
        self.timer, self.name = timer, name

    def __enter__(self):
        self.t0 = time.perf_counter()
        self.n0 = len(self.timer._intervals)
        _OPEN.append(self.timer)
        return self

    def __exit__(self, *exc):
        _OPEN.remove(self.timer)
        t1 = time.perf_counter()
        mine = [(max(a, self.t0), min(b, t1)) for a, b in self.timer._intervals[self.n0:]]
        entry = self.timer.sections.setdefault(self.name, {"wall_s": 0.0, "compile_s": 0.0})
        entry["wall_s"] += t1 - self.t0
        entry["compile_s"] += _union_length([(a, b) for a, b in mine if b > a])
        peak = device_peak_bytes()
        if peak is not None:
            entry["peak_bytes"] = float(peak)
        return False
