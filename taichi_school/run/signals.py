"""SIGINT and SIGTERM during a run: the first one asks the loop to stop after the
current chunk (then a checkpoint), a second one stops at once (:class:`HardStop`);
while the last files are being closed they are only reported."""
from __future__ import annotations

import signal
import threading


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


class StopSignals:
    """The run's SIGINT/SIGTERM handlers: ``install(log)`` ... ``restore()``.

    ``stop_signal`` is the first signal received (None before); set ``closing`` once
    the loop is closing its files."""

    def __init__(self):
        self.stop_signal = None
        self.closing = False
        self._old = {}

    def install(self, log) -> None:
        self._old = {}
        if threading.current_thread() is not threading.main_thread():
            return

        def handler(signum, frame):
            if self.closing:  # already writing the last files: let that finish
                log(f"{signal_name(signum)} received: already stopping, closing the files")
                return
            if self.stop_signal is None:
                self.stop_signal = signum
                log(f"{signal_name(signum)} received: finishing the current steps, then a "
                    "checkpoint (send it again to stop at once)")
            else:
                raise HardStop(signum)

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, handler)
            except (ValueError, OSError):
                pass

    def restore(self) -> None:
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):
                pass
        self._old = {}
