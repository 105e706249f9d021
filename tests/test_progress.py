"""Progress reports (mcdesign.logs.Progress and the sweep driver): lines off a terminal at every tenth of the
work, including inside the one chunk of a fused Monte Carlo; a time left measured after the first update, so
that compilation does not inflate it (checked against the arithmetic of a fake clock); no warning when the
package is imported in a notebook kernel without ipywidgets; nothing shown with ``progress=False``; the age of a
process (the ``startup`` of a sweep's wall-time table) against the clock of the process that started it."""

from __future__ import annotations

import copy
import logging
import subprocess
import sys
import textwrap
import time

import pytest

from mcdesign.config import load_yaml
from mcdesign.logs import Progress, logger
from mcdesign.timing import process_age_s
from tests.conftest import REPO, run_sweep

SMOKE = REPO / "tests" / "configs" / "smoke_mc.yaml"


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@pytest.fixture
def records():
    """The ``mcdesign`` logger's INFO messages during a test (stderr is not a terminal under pytest)."""
    h = _Records()
    old = logger.level
    logger.addHandler(h)
    logger.setLevel(logging.INFO)
    yield h.messages
    logger.removeHandler(h)
    logger.setLevel(old)


def test_time_left_excludes_a_slow_first_unit(records):
    """A first unit that takes 100 s (compilation), then units of 2 s: the time left is 2 s per unit left, the
    steady rate, not the mean over the compilation (which would say about 230 s for the 7 units left)."""
    clock = _Clock()
    p = Progress(10, "work", clock=clock, every_s=1e9)
    clock.t = 100.0
    p.update(1)
    assert p.seconds_left() is None  # one update: no steady rate yet
    for _ in range(2):
        clock.t += 2.0
        p.update(1)
    assert p.rate() == pytest.approx(0.5)
    assert p.seconds_left() == pytest.approx(7 * 2.0)
    assert "14 s left" in records[-1]
    assert "time left unknown yet" in records[0]
    for _ in range(7):
        clock.t += 2.0
        p.update(1)
    assert p.seconds_left() == 0.0 and "done in 118.0 s" in records[-1]


def test_lines_at_every_tenth_and_none_when_disabled(records):
    """Off a terminal: one line per tenth of the total (73 cells reported in 730 small steps, all within the
    throttle interval) and none at all with ``enabled=False``."""
    clock = _Clock()
    p = Progress(73, "cells", clock=clock, every_s=1e9)
    for _ in range(730):
        clock.t += 0.01
        p.update(0.1)
    assert len(records) == 10, records
    assert "(100 %)" in records[-1]
    records.clear()
    q = Progress(73, "cells", enabled=False, clock=clock)
    for _ in range(73):
        q.update(1)
    assert records == []


@pytest.mark.slow
def test_fused_sweep_reports_progress_inside_its_one_chunk(records):
    """The smoke grid's 9 Monte Carlo cells in one fused chunk (as the README's default run has its 73): at
    least 10 progress lines for the stage, not one at its end."""
    cfg = copy.deepcopy(load_yaml(SMOKE))
    cfg["montecarlo"].update(implementation="fused", chunk_cells=9)
    ds = run_sweep(cfg, progress=True)
    assert int(ds.failures.max()) > 0
    mc = [m for m in records if m.startswith("Monte Carlo")]
    assert len(mc) >= 10, records
    assert "(100 %)" in mc[-1]


def test_import_in_a_notebook_without_ipywidgets_does_not_warn():
    """tqdm's notebook detection (an ``ipykernel.zmqshell`` module and a ZMQ shell) mocked, ipywidgets missing:
    importing the package and making a progress report give no warning, and the report falls back to text
    lines. (Warnings are recorded, not raised: tqdm catches an exception raised by its own warning.)"""
    code = textwrap.dedent("""
        import sys, types, warnings, logging
        caught = warnings.catch_warnings(record=True)
        seen = caught.__enter__()
        warnings.simplefilter("always")
        class ZMQInteractiveShell: pass
        ipython = types.ModuleType("IPython"); ipython.get_ipython = lambda: ZMQInteractiveShell()
        sys.modules["IPython"] = ipython
        sys.modules["ipykernel"] = types.ModuleType("ipykernel")
        sys.modules["ipykernel.zmqshell"] = types.ModuleType("ipykernel.zmqshell")
        sys.modules["ipywidgets"] = None  # not installed
        import mcdesign
        from mcdesign.logs import Progress, configure
        configure(logging.INFO)
        p = Progress(2, "work")
        p.update(2)
        p.close()
        assert p.bar is None
        caught.__exit__(None, None, None)
        assert not seen, [f"{w.category.__name__}: {w.message}" for w in seen]
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Warning" not in r.stderr, r.stderr
    assert "mcdesign: work: 2/2 cells (100 %)" in r.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process start times are read from /proc")
def test_process_age_is_the_time_since_it_started():
    """A child process looked up first 1.2 s after it started (as ``startup`` is read after a sweep's imports)
    is 1.2 s old by this process's clock, give or take the 10 ms ticks and the start of the child itself."""
    t0 = time.perf_counter()
    child = subprocess.Popen(["sleep", "30"])
    try:
        time.sleep(1.2)
        age, elapsed = process_age_s(child.pid), time.perf_counter() - t0
    finally:
        child.kill()
        child.wait()
    assert elapsed - 0.3 <= age <= elapsed + 0.05, (age, elapsed)
    assert process_age_s() > 0.0
