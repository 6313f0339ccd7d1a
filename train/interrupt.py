"""Stopping a long command cleanly: SIGINT / SIGTERM become a request to stop at the next safe
point (the end of the current update or episode), and the result says where the work was saved.

    with StopRequest() as stop:
        for step in work:
            ...
            if stop:          # a signal came: save, then leave
                raise TrainingInterrupted(...)

A second signal while the first is being honoured raises ``KeyboardInterrupt`` at once (the way
out when saving itself hangs). Outside the main thread (where Python cannot install signal
handlers) the request is never set and the command runs to its end.
"""

from __future__ import annotations

import signal
import threading
from dataclasses import dataclass
from types import FrameType, TracebackType
from typing import Any

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
"""The signals that ask a long command to stop (Ctrl-C, ``kill``)."""


class StopRequest:
    """A flag set by the first SIGINT / SIGTERM while the ``with`` block runs (true once set).

    The handlers it replaces are put back on exit. ``signal_name`` names the signal received
    (None while none came); :meth:`exit_status` is the shell convention ``128 + signal``.
    """

    def __init__(self) -> None:
        self.signal: signal.Signals | None = None
        self._previous: dict[signal.Signals, Any] = {}

    def __bool__(self) -> bool:
        return self.signal is not None

    @property
    def signal_name(self) -> str | None:
        return None if self.signal is None else self.signal.name

    def exit_status(self) -> int:
        return 128 + int(self.signal) if self.signal is not None else 0

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}: stopping at once")
        self.signal = signal.Signals(signum)

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


@dataclass(frozen=True)
class Interrupted:
    """Where an interrupted command left its work: ``command`` (e.g. ``aeroground train``),
    ``signal_name``, ``progress`` (e.g. ``1536/3000 agent-steps``), ``saved`` (the checkpoint
    or file) and ``resume`` (the command line that continues it)."""

    command: str
    signal_name: str
    progress: str
    saved: str
    resume: str
    exit_status: int

    def message(self) -> str:
        """One line for the terminal."""
        return (f"{self.command}: stopped by {self.signal_name} at {self.progress}; saved "
                f"{self.saved}; continue with: {self.resume}")


class TrainingInterrupted(Exception):
    """Raised by a training or campaign function stopped by a signal after it saved its work
    (``info``: where, and how to continue)."""

    def __init__(self, info: Interrupted) -> None:
        super().__init__(info.message())
        self.info = info
