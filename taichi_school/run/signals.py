"""SIGINT and SIGTERM, from the first instruction of the command to its last.

One :class:`StopSignals` holds the handlers of a run; what a signal does depends on
the phase the run is in:

``early``
    nothing of the run exists yet (imports, parsing, the config): the signal raises
    :class:`EarlyStop` at once; nothing is written, no folder is left behind.
``starting``
    the run folder is taken and the simulation is being built (Taichi's import and
    compile, or the checkpoint's load): the first signal is recorded, the start-up
    finishes and the loop stops before its second step (the first record of a new run
    and a checkpoint are written, so ``--resume`` continues). A second one stops at
    once (:class:`HardStop`): nothing has been written to the folder yet.
``opening``
    the files are being created (a short stretch): a second signal is held until the
    loop starts, then stops it at once.
``running``
    the first signal asks the loop to stop after the current chunk (then a
    checkpoint); a second one stops at once.
``closing``
    the last files are being written: signals are only reported.

``python -m taichi_school`` installs the handlers (:func:`install_early`) before it
imports anything else; the ``run`` command hands them to the run, every other command
gets Python's own back before it starts.
"""
from __future__ import annotations

import signal
import sys
import threading

EARLY, STARTING, OPENING, RUNNING, CLOSING = "early", "starting", "opening", "running", "closing"
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class EarlyStop(BaseException):
    """A SIGINT/SIGTERM before the run touched its folder: stop, nothing was written."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


class HardStop(BaseException):
    """A second SIGINT/SIGTERM: stop at once."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _stderr_log(msg: str) -> None:
    print(f"taichi-school: {msg}", file=sys.stderr, flush=True)


class StopSignals:
    """The run's SIGINT/SIGTERM handlers: ``install(log)`` ... ``restore()``.

    ``phase`` is one of the module's phases (set it with :meth:`enter`);
    ``stop_signal`` is the first signal received in the phases from ``starting`` on
    (None before). ``log(msg)`` reports a signal (default: a line on stderr)."""

    def __init__(self, phase: str = STARTING):
        self.phase = phase
        self.stop_signal = None
        self.stop_phase = None  # the phase the first signal came in
        self.held = None  # a second signal during ``opening``
        self.log = _stderr_log
        self._old = {}

    @property
    def installed(self) -> bool:
        return bool(self._old)

    def install(self, log=None) -> "StopSignals":
        """Install the handlers (only from the main thread; again: only ``log`` changes)."""
        if log is not None:
            self.log = log
        if self._old or threading.current_thread() is not threading.main_thread():
            return self
        for sig in SIGNALS:
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except (ValueError, OSError):
                pass
        return self

    def enter(self, phase: str) -> None:
        """Go to ``phase``; entering ``running`` with a held second signal raises HardStop."""
        self.phase = phase
        if phase == RUNNING and self.held is not None:
            raise HardStop(self.held)

    def _handle(self, signum, frame):
        name = signal_name(signum)
        if self.phase == EARLY:
            raise EarlyStop(signum)
        if self.phase == CLOSING:  # already writing the last files: let that finish
            self.log(f"{name} received: already stopping, closing the files")
            return
        if self.stop_signal is None:
            self.stop_signal, self.stop_phase = signum, self.phase
            if self.phase == RUNNING:
                self.log(f"{name} received: finishing the current steps, then a checkpoint "
                         "(send it again to stop at once)")
            else:
                self.log(f"{name} received during the start-up: the run stops as soon as it "
                         "is set up, with its first record and a checkpoint that --resume "
                         "continues (send it again to stop at once)")
        elif self.phase == OPENING:
            if self.held is None:
                self.held = signum
                self.log(f"{name} received again: stopping once the files are open")
        else:
            raise HardStop(signum)

    def restore(self) -> None:
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        self._old = {}


#: The handlers :func:`install_early` installed (None before, or once taken).
_early: StopSignals | None = None


def early_stop_line(signum: int) -> str:
    """What the command prints when :class:`EarlyStop` ended it."""
    return (f"taichi-school: interrupted by {signal_name(signum)} while starting, before "
            "anything was written (nothing to resume)")


def install_early() -> StopSignals:
    """Install handlers in the ``early`` phase for this process (once; again: the same
    ones). The command line calls it first; :func:`take_early` hands them on."""
    global _early
    if _early is None or not _early.installed:
        _early = StopSignals(EARLY).install()
    return _early


def take_early() -> StopSignals | None:
    """The handlers :func:`install_early` installed, if they are still in place (and
    forget them: whoever takes them restores them)."""
    global _early
    early, _early = _early, None
    return early if early is not None and early.installed else None
