"""The signals that end a command line run: SIGINT (Ctrl-C), SIGTERM (a scheduler's time limit, ``timeout``,
``kill``) and SIGHUP (a closed terminal or session).

While ``mcdesign`` starts (the imports of the package and of JAX, before :func:`mcdesign.cli.main` runs),
nothing has been written yet: a signal prints one line and ends the process at once with ``128 + signal``
(130, 143, 129). From then on, inside :func:`raising_on_signals`, each of them raises :class:`Interrupted`
(a ``KeyboardInterrupt``) in the main thread, so that a sweep unwinds as for Ctrl-C: the chunk in flight is
abandoned, the completed chunks stay checkpointed and the output folder's lock is released; the CLI prints one
line and exits with ``128 + signal``. The signal is also remembered, so that code which swallows the exception
cannot make the run go on: :func:`check` raises it again (the sweep calls it before every chunk).

Python runs signal handlers between bytecodes of the main thread: a chunk whose compiled program is running
ends its computation first (seconds for the shipped configs), then the handler raises.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

__all__ = ["Interrupted", "SIGNALS", "exit_code", "exit_during_startup", "raising_on_signals", "check", "received"]

SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))
"""The signals handled (SIGHUP where the platform has it)."""

_received: list[int] = []


class Interrupted(KeyboardInterrupt):
    """A run ended by ``signum`` (one of :data:`SIGNALS`); ``exit_code`` is ``128 + signum``."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)

    @property
    def exit_code(self) -> int:
        return exit_code(self.signum)


def exit_code(signum: int) -> int:
    """The shell's exit status of a process ended by ``signum``: ``128 + signum``."""
    return 128 + int(signum)


def _is_cli_process() -> bool:
    """True while the process is the ``mcdesign`` command (``python -m mcdesign`` or the console script)."""
    argv = getattr(sys, "orig_argv", sys.argv)
    as_module = any(a == "-m" and b == "mcdesign" for a, b in zip(argv, argv[1:])) or "-mmcdesign" in argv
    return as_module or os.path.basename(sys.argv[0] if sys.argv else "") == "mcdesign"


def _exit_now(signum, frame) -> None:
    os.write(2, f"mcdesign: {signal.Signals(signum).name} during startup: stopped before any work, nothing "
                f"written\n".encode())
    os._exit(exit_code(signum))


def exit_during_startup() -> None:
    """In the ``mcdesign`` command only (library imports keep their handlers): until :func:`raising_on_signals`
    takes over, each of :data:`SIGNALS` prints one line and exits with ``128 + signal``."""
    if _is_cli_process() and threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, _exit_now)


def _raise(signum, frame) -> None:
    _received.append(int(signum))
    raise Interrupted(signum)


def _quiet_unraisable(previous):
    """An ``sys.unraisablehook`` that drops :class:`Interrupted` raised where Python cannot propagate it (a
    garbage-collector callback, a ``__del__``): the signal is remembered and :func:`check` raises it again, so
    its "Exception ignored in ..." report would only be noise; anything else goes to ``previous``."""
    def hook(unraisable):
        if not isinstance(unraisable.exc_value, Interrupted):
            previous(unraisable)
    return hook


@contextlib.contextmanager
def raising_on_signals():
    """Within the block, each of :data:`SIGNALS` raises :class:`Interrupted` in the main thread (and is
    remembered for :func:`check`; where Python cannot propagate it, it is not reported as an ignored exception);
    the previous handlers are restored at its end. Outside the main thread
    (where Python cannot install handlers) the block changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _received.clear()
    previous = {s: signal.signal(s, _raise) for s in SIGNALS}
    previous_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_unraisable(previous_hook)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        sys.unraisablehook = previous_hook
        _received.clear()


def received() -> int | None:
    """The first signal received inside the current :func:`raising_on_signals` block, or None."""
    return _received[0] if _received else None


def check() -> None:
    """Raise :class:`Interrupted` again if a signal was received (its exception may have been swallowed)."""
    if _received:
        raise Interrupted(_received[0])
