"""Interruptions: SIGTERM and SIGHUP become an exception, and never land inside a write.

A long job (the runner, an imitation run, a self-play run) inherits :class:`SignalGuard`: while
its body runs inside ``_install_signal_handlers()``, Ctrl-C raises ``KeyboardInterrupt`` and SIGTERM /
SIGHUP raise :class:`TrainingInterrupted`; while ``_critical`` is > 0 (a checkpoint or snapshot being
written) a signal waits and is raised by ``_raise_pending()`` once the write is complete.
"""

from __future__ import annotations

import copy
import signal
import threading
from typing import Any, Callable


class TrainingInterrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived; the job saved its last completed unit of work and stopped."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"training stopped by {signal.Signals(signum).name}")


class SignalGuard:
    """Signal handling shared by the long-running loops (see the module docstring)."""

    def __init__(self) -> None:
        self._critical = 0  # > 0 while a checkpoint or snapshot is being written: signals wait
        self._pending_signal: int | None = None

    def _install_signal_handlers(self) -> Callable[[], None]:
        """SIGTERM / SIGHUP raise :class:`TrainingInterrupted` (Ctrl-C raises KeyboardInterrupt already).

        While a checkpoint or snapshot is being written the signal waits until it is complete, so
        nothing on disk or in memory is ever half written. Only the main thread can own handlers.
        """
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        old: dict[int, Any] = {}

        def handler(signum: int, frame: Any) -> None:
            if self._critical:
                self._pending_signal = signum
                return
            raise TrainingInterrupted(signum) if signum != signal.SIGINT else KeyboardInterrupt()

        for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
            if sig is None:
                continue
            try:
                old[sig] = signal.signal(sig, handler)
            except (ValueError, OSError):  # not allowed here (embedded interpreter): keep the default
                pass

        def restore() -> None:
            for sig, h in old.items():
                signal.signal(sig, h)
        return restore

    def guarded(self, write: Callable[[], Any]) -> Any:
        """Run ``write`` (a checkpoint, a snapshot, a file a checkpoint relies on) with signals held until it is complete."""
        self._critical += 1
        try:
            return write()
        finally:
            self._critical -= 1

    def _take_snapshot(self) -> None:
        """Keep an in-memory copy of ``state_dict()``: what an interruption writes (the last completed unit)."""
        self._snapshot = self.guarded(lambda: copy.deepcopy(self.state_dict()))  # type: ignore[attr-defined]
        self._raise_pending()

    def _raise_pending(self) -> None:
        if self._pending_signal is not None and not self._critical:
            signum, self._pending_signal = self._pending_signal, None
            raise TrainingInterrupted(signum) if signum != signal.SIGINT else KeyboardInterrupt()

