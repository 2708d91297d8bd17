"""The paper's encoder: ResNet-18 on a stack of 4 RGB frames, giving the RL state 512 x 4 x 4.

Differences from torchvision's ResNet-18, as the paper's supplementary describes them:
``conv1`` takes 3 x frames channels; average pooling and the classifier are removed; a final
``Conv(512 -> 512, k=2, s=2) + BatchNorm`` turns the 512 x 9 x 9 trunk output at 288 x 288
into the 512 x 4 x 4 = 8192 features. Downsampling shortcuts are 2x2 convolutions (the
paper; an odd input is padded by one row and column at the bottom right so that the
shortcut meets the main path) or 1x1 (the authors' release, where the attribute was set
after construction and the weights stayed 1x1).

Smaller inputs keep the 4 x 4 grid: where the trunk would end below 8 x 8, the stem's max
pool is dropped (doubling the grid), and the final convolution is ``k=2, s=2`` from 8 or 9,
else ``k = grid - 3, s=1``: 288 -> 9 -> 4, 128 -> 8 -> 4 (no pool), 96 -> 6 -> 4 (k=3),
64 -> 4 -> 4 (k=1).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STATE_GRID = 4
STATE_CHANNELS = 512


class BasicBlock(nn.Module):
    def __init__(self, inputs: int, outputs: int, stride: int, shortcut_kernel: int):
        super().__init__()
        self.conv1 = nn.Conv2d(inputs, outputs, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(outputs)
        self.conv2 = nn.Conv2d(outputs, outputs, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(outputs)
        self.shortcut = None
        if stride != 1 or inputs != outputs:
            self.shortcut = nn.Sequential(nn.Conv2d(inputs, outputs, shortcut_kernel, stride, bias=False), nn.BatchNorm2d(outputs))
        self.shortcut_kernel = shortcut_kernel

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))  # (B, C_out, ceil(H / s), ceil(W / s))
        out = self.bn2(self.conv2(out))
        if self.shortcut is None:
            return F.relu(out + x)
        if self.shortcut_kernel == 2 and (x.shape[-1] % 2 or x.shape[-2] % 2):
            x = F.pad(x, (0, x.shape[-1] % 2, 0, x.shape[-2] % 2))  # 2x2 stride-2 on an odd size
        return F.relu(out + self.shortcut(x))


def final_layer_plan(resolution: int) -> tuple[bool, int, int]:
    """(keep the stem's max pool, final kernel, final stride) that end on a 4 x 4 grid."""
    grid = resolution
    for _ in range(5):  # conv1 and max pool (stride 2 each), then layers 2-4
        grid = (grid + 1) // 2
    keep_pool = grid >= 8
    if not keep_pool:
        grid *= 2
    if grid >= 8:
        return keep_pool, 2, 2
    if grid < STATE_GRID:
        raise ValueError(f"resolution {resolution}: too small for a {STATE_GRID}x{STATE_GRID} state (at least 64)")
    return keep_pool, grid - STATE_GRID + 1, 1


class ResNet18Encoder(nn.Module):
    """Float frames (B, 3 * frames, H, W), stacked oldest first, to the state (B, 512, 4, 4)."""

    def __init__(self, resolution: int, frames: int = 4, shortcut_kernel: int = 2):
        super().__init__()
        if shortcut_kernel not in (1, 2):
            raise ValueError(f"shortcut_kernel must be 1 (the release) or 2 (the paper), got {shortcut_kernel}")
        keep_pool, kernel, stride = final_layer_plan(resolution)
        self.stem = nn.Sequential(nn.Conv2d(3 * frames, 64, 7, 2, 3, bias=False), nn.BatchNorm2d(64), nn.ReLU(inplace=True),
                                  *([nn.MaxPool2d(3, 2, 1)] if keep_pool else []))
        widths = (64, 128, 256, 512)
        layers, inputs = [], 64
        for i, width in enumerate(widths):
            stride_i = 1 if i == 0 else 2
            layers += [BasicBlock(inputs, width, stride_i, shortcut_kernel), BasicBlock(width, width, 1, shortcut_kernel)]
            inputs = width
        self.trunk = nn.Sequential(*layers)
        self.to_state = nn.Sequential(nn.Conv2d(512, STATE_CHANNELS, kernel, stride), nn.BatchNorm2d(STATE_CHANNELS))
        self.resolution, self.frames = resolution, frames

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        trunk = self.trunk(self.stem(x))  # (B, 512, g, g): g = 9 at 288
        return self.to_state(trunk)  # (B, 512, 4, 4): the implicit affordances
