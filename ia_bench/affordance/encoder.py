"""The paper's encoder: ResNet-18 on a stack of 4 RGB frames, giving the RL state 512 x 4 x 4.

Differences from torchvision's ResNet-18, as the paper's supplementary describes them:
``conv1`` takes 3 x frames channels; average pooling and the classifier are removed; a final
``Conv(512 -> 512, k=2, s=2) + BatchNorm`` turns the 512 x 9 x 9 trunk output at 288 x 288
into the 512 x 4 x 4 = 8192 features. Downsampling shortcuts are 2x2 convolutions (the
paper; an odd input is padded by one row and column at the bottom right so that the
shortcut meets the main path) or 1x1 (the authors' release, where the attribute was set
after construction and the weights stayed 1x1).

The state's grid g is a choice (``EncoderVariant.state_grid``): the paper's 4, or a smaller one
that lets a small input keep the stem's max pool. Where the trunk would end below g x g, the
max pool is dropped (doubling the trunk's grid, at 4x the cost of every layer after it); the
final convolution has stride 2 from a trunk of at least 2g, else stride 1 and
``k = trunk - g + 1``. For g = 4: 288 -> 9 -> 4 (k=2, s=2), 96 -> 6 -> 4 (no pool, k=3),
64 -> 4 -> 4 (no pool, k=1); for g = 2: 64 -> 2 -> 2 (the pool kept, k=1), the mini scale's.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STATE_GRID = 4  # the paper's 512 x 4 x 4 = 8192 features
STATE_CHANNELS = 512


def state_size(grid: int = STATE_GRID) -> int:
    """The RL state's size, 512 x grid x grid features."""
    return STATE_CHANNELS * grid**2


class BasicBlock(nn.Module):
    def __init__(self, inputs: int, outputs: int, stride: int, shortcut_kernel: int):
        super().__init__()
        self.conv1 = nn.Conv2d(inputs, outputs, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(outputs)
        self.conv2 = nn.Conv2d(outputs, outputs, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(outputs)
        self.shortcut = None
        if stride != 1 or inputs != outputs:
            self.shortcut = nn.Sequential(
                nn.Conv2d(inputs, outputs, shortcut_kernel, stride, bias=False), nn.BatchNorm2d(outputs)
            )
        self.shortcut_kernel = shortcut_kernel

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))  # (B, C_out, ceil(H / s), ceil(W / s))
        out = self.bn2(self.conv2(out))
        if self.shortcut is None:
            return F.relu(out + x)
        if self.shortcut_kernel == 2 and (x.shape[-1] % 2 or x.shape[-2] % 2):
            x = F.pad(x, (0, x.shape[-1] % 2, 0, x.shape[-2] % 2))  # 2x2 stride-2 on an odd size
        return F.relu(out + self.shortcut(x))


def final_layer_plan(resolution: int, grid: int = STATE_GRID) -> tuple[bool, int, int]:
    """(keep the stem's max pool, final kernel, final stride) that end on a ``grid`` x ``grid`` state."""
    trunk = resolution
    for _ in range(5):  # conv1 and max pool (stride 2 each), then layers 2-4
        trunk = (trunk + 1) // 2
    keep_pool = trunk >= grid
    if not keep_pool:
        trunk *= 2
    if trunk < grid:
        raise ValueError(f"resolution {resolution}: too small for a {grid}x{grid} state (at least {16 * grid})")
    if trunk >= 2 * grid:
        return keep_pool, max(2, trunk - 2 * grid + 1), 2
    return keep_pool, trunk - grid + 1, 1


class ResNet18Encoder(nn.Module):
    """Float frames (B, 3 * frames, H, W), stacked oldest first, to the state (B, 512, g, g)."""

    def __init__(self, resolution: int, frames: int = 4, shortcut_kernel: int = 2, grid: int = STATE_GRID):
        super().__init__()
        if shortcut_kernel not in (1, 2):
            raise ValueError(f"shortcut_kernel must be 1 (the release) or 2 (the paper), got {shortcut_kernel}")
        keep_pool, kernel, stride = final_layer_plan(resolution, grid)
        self.stem = nn.Sequential(
            nn.Conv2d(3 * frames, 64, 7, 2, 3, bias=False),
            nn.BatchNorm2d(64),
            nn.ReLU(inplace=True),
            *([nn.MaxPool2d(3, 2, 1)] if keep_pool else []),
        )
        widths = (64, 128, 256, 512)
        layers, inputs = [], 64
        for i, width in enumerate(widths):
            stride_i = 1 if i == 0 else 2
            layers += [
                BasicBlock(inputs, width, stride_i, shortcut_kernel),
                BasicBlock(width, width, 1, shortcut_kernel),
            ]
            inputs = width
        self.trunk = nn.Sequential(*layers)
        self.to_state = nn.Sequential(nn.Conv2d(512, STATE_CHANNELS, kernel, stride), nn.BatchNorm2d(STATE_CHANNELS))
        self.resolution, self.frames, self.grid = resolution, frames, grid

    @property
    def state_size(self) -> int:
        """S = 512 g^2, the flattened state's size."""
        return state_size(self.grid)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        trunk = self.trunk(self.stem(x))  # (B, 512, t, t): t = 9 at 288
        return self.to_state(trunk)  # (B, 512, g, g): the implicit affordances
