"""SIGTERM as an exception in the job's main thread, and a check that raises it again where
Python dropped it.

A signal handler's exception is raised in whatever the main thread runs at that moment; if
that is a finaliser (``__del__``, a weakref callback, the garbage collector's), Python prints
"Exception ignored" and goes on, and the job would run to its end after a ``kill``. So the
handler also records the signal, and :func:`check` raises it again: after each checkpoint of
the pretrain stage, each round of the train stage and each episode of the evaluate stage
(the callbacks the pipeline passes their loops), and in the app after each stage.
"""

from __future__ import annotations

import signal
import threading


class Terminated(BaseException):
    """SIGTERM, raised where the job is (a BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` on the way swallows it)."""


_received = threading.Event()


def install() -> None:
    """From now on SIGTERM raises :class:`Terminated` in the main thread."""
    _received.clear()
    signal.signal(signal.SIGTERM, _terminate)


def check() -> None:
    """Raise :class:`Terminated` if SIGTERM arrived (whether or not its exception got through)."""
    if _received.is_set():
        raise Terminated()


def _terminate(signum, frame) -> None:
    _received.set()
    raise Terminated()
