"""Ctrl-C that is never lost: a SIGINT remembered until a chunk boundary acts on it.

Python raises KeyboardInterrupt wherever the main thread happens to be when the
signal arrives. If that is inside a callback whose exceptions are ignored (a
garbage-collection callback of JAX, a ``__del__``), the interrupt is printed as
"Exception ignored" and swallowed, and the run simply goes on. Within
`interruptible()` the handler still raises at once, as the default one does, but
it also records the signal, and `raise_if_interrupted()` (called by the runner
after every chunk) raises it again if it was swallowed.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

_pending = threading.Event()


def _handler(signum, frame):
    _pending.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Within this block a SIGINT raises KeyboardInterrupt and stays pending until acted on.

    Takes effect only in the main thread and only over Python's default handler (a handler someone
    else installed, e.g. a notebook kernel's, is left alone); nested blocks share the outer one.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler:
        yield
        return
    _pending.clear()
    signal.signal(signal.SIGINT, _handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _pending.clear()


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a SIGINT arrived in `interruptible()` and was swallowed since."""
    if _pending.is_set():
        _pending.clear()
        raise KeyboardInterrupt
