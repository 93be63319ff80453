"""Ctrl-C between chunks: a SIGINT is recorded and acted on at the next chunk boundary.

Python's own handler raises KeyboardInterrupt wherever the main thread happens
to be. Inside a callback whose exceptions are ignored (a garbage-collection
callback of JAX, a ``__del__``) the interrupt is then printed as "Exception
ignored ... Traceback" and swallowed, and the run simply goes on. Within
`interruptible()` a first SIGINT only records itself; the runner calls
`raise_if_interrupted()` after every call, which costs at most the rest of the
chunk in flight (the computation itself is not interruptible from Python
anyway). A second SIGINT raises at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator

_pending = threading.Event()


NOTICE = b"mmjax: interrupted; stopping after the computation in flight (Ctrl-C again to stop at once)\n"


def _handler(signum, frame):
    if _pending.is_set():  # a second Ctrl-C: stop at once (and the first is acted on with it)
        _pending.clear()
        raise KeyboardInterrupt
    _pending.set()
    os.write(2, NOTICE)


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Within this block a first SIGINT is deferred to `raise_if_interrupted()` (or to the block's end).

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
    raise_if_interrupted()  # a Ctrl-C after the last boundary: acted on here


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a SIGINT arrived in `interruptible()` since it was last acted on."""
    if _pending.is_set():
        _pending.clear()
        raise KeyboardInterrupt
