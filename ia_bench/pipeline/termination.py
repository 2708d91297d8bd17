"""SIGTERM as an exception in the job's main thread, and a check that raises it again where
Python dropped it.

A signal handler's exception is raised in whatever the main thread runs at that moment; if
that is a finaliser (``__del__``, a weakref callback, the garbage collector's), Python prints
"Exception ignored" and goes on, and the job would run to its end after a ``kill``. So the
handler also records the signal, and :func:`check` raises it again: after each checkpoint of
the pretrain stage and each episode of the evaluate stage (the callbacks the pipeline passes
their loops), and in the app after each stage. The train stage defers it instead
(:func:`deferred`): its loop stops at the end of a round, checkpoints there, and the stage
raises it then, so that a killed run loses none of its steps.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class Terminated(BaseException):
    """SIGTERM, raised where the job is (a BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` on the way swallows it)."""


_received = threading.Event()


def install() -> None:
    """From now on SIGTERM raises :class:`Terminated` in the main thread."""
    _received.clear()
    signal.signal(signal.SIGTERM, _terminate)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Within: SIGTERM is only recorded (:func:`requested`), for the code to stop where it can
    save its state; :func:`check` raises it afterwards."""
    previous = signal.signal(signal.SIGTERM, _record)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def requested() -> bool:
    """Whether SIGTERM has arrived."""
    return _received.is_set()


def check() -> None:
    """Raise :class:`Terminated` if SIGTERM arrived (whether or not its exception got through)."""
    if _received.is_set():
        raise Terminated()


def _terminate(signum, frame) -> None:
    _received.set()
    raise Terminated()


def _record(signum, frame) -> None:
    _received.set()
