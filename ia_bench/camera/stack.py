"""Frame stacks: the last frames at configured offsets (the paper stacks 4)."""

from __future__ import annotations

from collections import deque

import numpy as np


class FrameStack:
    """Keeps the last ``-min(offsets) + 1`` frames; ``stack()`` returns those at ``offsets``
    (oldest first). On ``reset`` the history is filled with the first frame."""

    def __init__(self, offsets: tuple[int, ...]):
        self.offsets = offsets
        self.frames: deque[np.ndarray] = deque(maxlen=-min(offsets) + 1)

    def reset(self, frame: np.ndarray) -> None:
        self.frames.clear()
        self.frames.extend([frame] * self.frames.maxlen)

    def push(self, frame: np.ndarray) -> None:
        self.frames.append(frame)

    def stack(self) -> np.ndarray:
        last = len(self.frames) - 1
        return np.stack([self.frames[last + o] for o in self.offsets])
