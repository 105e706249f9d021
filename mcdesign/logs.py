"""Messages and progress: the ``mcdesign`` logger and a progress report that is a bar on a terminal and plain
lines elsewhere (CI logs, batch jobs, files).

The CLI sets the level: default INFO, ``-q`` WARNING, ``-v`` DEBUG. Library users configure ``logging`` as
usual; without configuration the package prints nothing below WARNING.
"""

from __future__ import annotations

import logging
import sys
import time

from tqdm.auto import tqdm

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
    """Progress of ``total`` units: a tqdm bar on a terminal; otherwise an INFO line at most every
    ``every_s`` seconds (and at the end) with the count, the rate and the time left."""

    def __init__(self, total: int, label: str, unit: str = "cell", *, enabled: bool = True, every_s: float = 10.0):
        self.total, self.label, self.unit, self.every = int(total), label, unit, every_s
        self.enabled = enabled and total > 0 and logger.isEnabledFor(logging.INFO)
        self.tty = self.enabled and sys.stderr.isatty()
        self.bar = tqdm(total=total, desc=label, unit=unit, dynamic_ncols=True, mininterval=0.5) if self.tty else None
        self.done, self.t0, self.last = 0, time.time(), time.time()

    def update(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(n)
        elif self.enabled and (time.time() - self.last >= self.every or self.done >= self.total):
            self.last = time.time()
            el = self.last - self.t0
            rate = self.done / el if el > 0 else float("inf")
            left = (self.total - self.done) / rate if rate > 0 else float("inf")
            logger.info("%s: %d/%d %ss (%.0f %%), %.3g %s/s, %.0f s left", self.label, self.done, self.total,
                        self.unit, 100.0 * self.done / self.total, rate, self.unit, left)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
