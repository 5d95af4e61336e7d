"""Stopping a long run cleanly on SIGINT / SIGTERM: between units of work, never in the middle of a write.

:func:`stop_requests` replaces the handlers of SIGINT and SIGTERM while a run goes on: the first signal only
sets a flag, which the run checks between units (it then raises :class:`RunInterrupted`, exit code 130), and
gives the signals their former handlers back, so a second one acts at once as usual (Ctrl-C: ``KeyboardInterrupt``;
SIGTERM: termination). Every output is written atomically either way.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

from twinspect.core.errors import TwinspectError

__all__ = ["RunInterrupted", "StopFlag", "stop_requests"]


class RunInterrupted(TwinspectError):
    """A run stopped on SIGINT / SIGTERM between two units of work; the CLI exits with 130."""

    exit_code = 130


class StopFlag:
    """Set by the first SIGINT / SIGTERM: ``signal`` names it (``None`` while none came)."""

    def __init__(self) -> None:
        self.signal: str | None = None

    def __bool__(self) -> bool:
        return self.signal is not None


@contextmanager
def stop_requests(signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[StopFlag]:
    """Catch ``signals`` as stop requests for the duration (only in the main thread; elsewhere a no-op).

    Yields
    ------
    StopFlag
        True once a stop was requested; a second signal then gets the handler the signal had before.
    """
    flag = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous: dict[signal.Signals, Any] = {}

    def give_back() -> None:
        for s, handler in previous.items():
            signal.signal(s, handler)

    def request(signum: int, _frame: FrameType | None) -> None:
        flag.signal = signal.Signals(signum).name
        give_back()

    previous.update({s: signal.signal(s, request) for s in signals})
    try:
        yield flag
    finally:
        give_back()
