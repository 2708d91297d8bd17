"""The training loops' clock: wall seconds, less the time their process stood stopped.

Figure 7 puts agents side by side over hours of training (the encoder's supervised phase, then
RL), so a run's seconds must be the loop's own. A job stopped by SIGSTOP (a campaign paused
for a benchmark, a job suspended from its shell) and continued later would otherwise count the
pause as training: the monotonic clock runs on while a process is stopped. The process cannot
see the stop itself, only the SIGCONT that ends it, so a pause is counted from the loop's last
reading before it (the end of the round or batch it was in; at most that much work is dropped
with it) to the SIGCONT.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator


class RunClock:
    """Seconds since construction, less the pauses seen (:meth:`counting` watches for them)."""

    def __init__(self) -> None:
        self.began = self.read_at = time.perf_counter()
        self.stopped_s = 0.0

    def seconds(self) -> float:
        """The running seconds so far; a reading is where a later pause is counted from."""
        self.read_at = time.perf_counter()
        return self.read_at - self.began - self.stopped_s

    @contextlib.contextmanager
    def counting(self) -> Iterator[RunClock]:
        """Within: each SIGCONT takes the time since the last reading off the clock. Only the
        main thread can handle signals; elsewhere the clock counts pauses as running."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = signal.signal(signal.SIGCONT, self._continued)
        try:
            yield self
        finally:
            signal.signal(signal.SIGCONT, previous)

    def _continued(self, signum, frame) -> None:
        now = time.perf_counter()
        self.stopped_s += now - self.read_at
        self.read_at = now
