"""A process-wide request to stop (Ctrl-C): training loops end at their next step.

SIGINT reaches only the main thread; ψ/FQE training runs in worker threads that would otherwise
finish their whole step budget before the run could end. The handler sets a flag the loops check.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_REQUESTED = threading.Event()


class StopRequested(KeyboardInterrupt):
    """Raised in a worker's loop after Ctrl-C: an interrupt, never a policy's failure."""


def request_stop() -> None:
    _REQUESTED.set()


def raise_if_stop_requested() -> None:
    if _REQUESTED.is_set():
        raise StopRequested("stopped: the run was interrupted (Ctrl-C)")


@contextlib.contextmanager
def stop_on_interrupt() -> Iterator[None]:
    """While inside: Ctrl-C asks every loop to stop, then interrupts the main thread as usual."""
    previous = signal.getsignal(signal.SIGINT)
    if threading.current_thread() is not threading.main_thread() or previous is signal.SIG_IGN:
        yield  # signals can only be handled in the main thread; an ignored SIGINT stays ignored
        return

    def handler(signum, frame):
        request_stop()
        if callable(previous):
            previous(signum, frame)  # Python's default handler raises KeyboardInterrupt
        else:
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _REQUESTED.clear()
