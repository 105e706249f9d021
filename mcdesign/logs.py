"""Messages and progress: the ``mcdesign`` logger and a progress report that is a bar on a terminal or in a
notebook and plain lines elsewhere (CI logs, batch jobs, files).

The CLI sets the level: default INFO, ``-q`` WARNING, ``-v`` DEBUG. Library users configure ``logging`` as
usual; without configuration the package prints nothing below WARNING.
"""

from __future__ import annotations

import logging
import sys
import time

__all__ = ["logger", "configure", "Progress"]

logger = logging.getLogger("mcdesign")


class _StderrHandler(logging.Handler):
    """Writes to whatever ``sys.stderr`` is at the moment of the message (so redirections apply)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(self.format(record), file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def configure(level: int = logging.INFO) -> None:
    """Print the package's messages at ``level`` and above on stderr as ``mcdesign: MESSAGE``."""
    for h in list(logger.handlers):
        if isinstance(h, _StderrHandler):
            logger.removeHandler(h)
    h = _StderrHandler()
    h.setFormatter(logging.Formatter("mcdesign: %(message)s"))
    logger.addHandler(h)
    logger.setLevel(level)
    logger.propagate = False


class Progress:
    """Progress of ``total`` units (cells; fractions of a cell when a stage reports inside a chunk).

    Where it shows:

    * in a Jupyter notebook with ``ipywidgets`` installed: a notebook bar (``tqdm.auto``);
    * on a terminal (stderr is a TTY) with the ``mcdesign`` logger at INFO: a text bar (``tqdm``);
    * elsewhere (CI logs, batch jobs, files, a notebook without ``ipywidgets``) with the logger at INFO: an INFO
      line each time another ``1/parts`` of the total is done, at least every ``every_s`` seconds while
      updates arrive, and at the end: the count, the rate and the time left.

    ``enabled=False`` (the API's ``progress=False``) shows nothing. Nothing is imported from ``tqdm`` before a
    bar is made, so importing the package never warns (tqdm's notebook detection warns when ``ipywidgets`` is
    missing).

    The rate and the time left exclude the wait for the first update, which holds the tracing, compilation
    and loading of the stage's programs (seconds to minutes, against the steady rate of the work): they are
    measured from the first update on, ``(done - done_1) / (t - t_1)``, and the time left is unknown until a
    second update. ``clock`` (seconds, monotonic) is the time source.
    """

    def __init__(self, total: float, label: str, unit: str = "cell", *, enabled: bool = True,
                 every_s: float = 10.0, parts: int = 10, clock=time.monotonic):
        self.total, self.label, self.unit, self.every, self.parts = total, label, unit, every_s, max(1, int(parts))
        self.clock = clock
        self.done = 0.0
        self.first: tuple[float, float] | None = None  # (done, time) at the first update: the end of compilation
        self.t0 = self.last = clock()
        self.next_part = 1
        notebook = enabled and total > 0 and _notebook_bars()
        self.enabled = enabled and total > 0 and (notebook or logger.isEnabledFor(logging.INFO))
        self.bar = None
        if self.enabled and (notebook or sys.stderr.isatty()):
            if notebook:
                from tqdm.auto import tqdm
            else:
                from tqdm.std import tqdm
            self.bar = tqdm(total=total, desc=label, unit=unit, dynamic_ncols=True, mininterval=0.5,
                            bar_format="{l_bar}{bar}| {n:.4g}/{total:.4g} {unit}s [{elapsed}{postfix}]")

    def rate(self) -> float | None:
        """Units per second since the first update (compilation excluded); None before a second update."""
        if self.first is None:
            return None
        dn, dt = self.done - self.first[0], self.clock() - self.first[1]
        return dn / dt if dn > 0 and dt > 0 else None

    def seconds_left(self) -> float | None:
        """The time left at :meth:`rate` [s]; 0 when done, None while the rate is unknown."""
        if self.done >= self.total:
            return 0.0
        r = self.rate()
        return None if r is None else (self.total - self.done) / r

    def update(self, n: float) -> None:
        """``n`` more units done (nothing happens for ``n <= 0``)."""
        if n <= 0:
            return
        self.done += n
        now = self.clock()
        if self.first is None:
            self.first = (self.done, now)
        if not self.enabled:
            return
        left = self.seconds_left()
        if self.bar is not None:
            if left is not None:
                self.bar.set_postfix_str(f"{left:.0f} s left", refresh=False)
            self.bar.update(n)
            return
        part_done = self.done >= self.total * self.next_part / self.parts - 1e-9 * self.total
        if part_done or now - self.last >= self.every or self.done >= self.total:
            self.last = now
            while self.done >= self.total * self.next_part / self.parts - 1e-9 * self.total:
                self.next_part += 1
            r = self.rate()
            rate = "rate unknown yet" if r is None else f"{r:.3g} {self.unit}s/s"
            if self.done >= self.total:
                when = f"done in {now - self.t0:.1f} s"
            else:
                when = "time left unknown yet" if left is None else f"{left:.0f} s left"
            logger.info("%s: %s/%s %ss (%.0f %%), %s, %s", self.label, _count(self.done), _count(self.total),
                        self.unit, 100.0 * self.done / self.total, rate, when)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _count(x: float) -> str:
    """A count as the reader expects it: whole numbers in full (``10000``), parts of a chunk to 4 digits."""
    return str(int(round(x))) if abs(x - round(x)) < 1e-6 else f"{x:.4g}"


def _notebook_bars() -> bool:
    """Whether this process runs in a Jupyter kernel (tqdm's own test) with ``ipywidgets`` importable."""
    if "ipykernel.zmqshell" not in sys.modules:
        return False
    try:
        shell = sys.modules["IPython"].get_ipython().__class__.__name__.lower()
    except Exception:  # noqa: BLE001 - a kernel without a usable IPython
        return False
    if "qt" in shell or "spyder" in shell:
        return False
    try:
        import ipywidgets  # noqa: F401
    except ImportError:
        return False
    return True
