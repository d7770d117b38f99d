"""SIGTERM and Ctrl-C during a co-simulation (shell): the run ends after its step, with its report."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[int], None]) -> Iterator[None]:
    """SIGTERM and SIGINT call ``stop`` once, then have their default effect (a second Ctrl-C
    ends the run at once); only in the main thread, where Python delivers signals."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    # a signal ignored (SIG_IGN: a background job's SIGINT) stays ignored; None: not set from Python
    before = {n: h if h is not None else signal.SIG_DFL
              for n in (signal.SIGTERM, signal.SIGINT) if (h := signal.getsignal(n)) != signal.SIG_IGN}
    signums = tuple(before)

    def once(signum: int, _frame: Any) -> None:
        for n in signums:
            signal.signal(n, before[n])
        stop(signum)

    for n in signums:
        signal.signal(n, once)
    try:
        yield
    finally:
        for n in signums:
            signal.signal(n, before[n])
