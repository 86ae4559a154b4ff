"""A process-wide request to stop (Ctrl-C, or SIGTERM from a supervisor): training loops end at
their next step.

Signals reach only the main thread; ψ/FQE training runs in worker threads that would otherwise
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


class TerminationRequested(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM (`kill`, systemd, a container's stop): handled as Ctrl-C is,
    so that the run is marked interrupted and ends within a step instead of finishing its tasks."""


def request_stop() -> None:
    _REQUESTED.set()


def raise_if_stop_requested() -> None:
    if _REQUESTED.is_set():
        raise StopRequested("stopped: the run was interrupted (Ctrl-C)")


@contextlib.contextmanager
def stop_on_interrupt() -> Iterator[None]:
    """While inside: Ctrl-C asks every loop to stop, then interrupts the main thread as usual; SIGTERM
    does the same and raises TerminationRequested."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signals can only be handled in the main thread
        return
    previous = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}

    def interrupt(signum, frame):
        request_stop()
        if callable(previous[signal.SIGINT]):
            previous[signal.SIGINT](signum, frame)  # Python's default handler raises KeyboardInterrupt
        else:
            raise KeyboardInterrupt

    def terminate(signum, frame):
        request_stop()
        raise TerminationRequested("stopped by SIGTERM")

    for number, handler in ((signal.SIGINT, interrupt), (signal.SIGTERM, terminate)):
        if previous[number] is not signal.SIG_IGN:  # an ignored signal stays ignored
            signal.signal(number, handler)
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        _REQUESTED.clear()
