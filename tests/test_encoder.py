"""The ResNet-18 encoder keeps its 512 x g x g state (the paper's g = 4, the mini scale's 2) at
every supported resolution."""

from __future__ import annotations

import pytest
import torch

from ia_bench.affordance.encoder import ResNet18Encoder, final_layer_plan
from ia_bench.camera.spec import SUPPORTED_RESOLUTIONS


@pytest.mark.parametrize("resolution", SUPPORTED_RESOLUTIONS)
@pytest.mark.parametrize("shortcut_kernel", [1, 2])
@pytest.mark.parametrize("grid", [4, 2])
def test_state_is_512xgxg(resolution, shortcut_kernel, grid):
    torch.manual_seed(0)
    encoder = ResNet18Encoder(resolution, frames=4, shortcut_kernel=shortcut_kernel, grid=grid).eval()
    with torch.no_grad():
        state = encoder(torch.rand(2, 12, resolution, resolution))
    assert state.shape == (2, 512, grid, grid) and state.flatten(1).shape[1] == encoder.state_size == 512 * grid**2


def test_the_paper_size_uses_the_papers_final_layer():
    assert final_layer_plan(288) == (True, 2, 2)  # 9 x 9 -> Conv(k2, s2) -> 4 x 4, as in the paper
    assert final_layer_plan(96) == (False, 3, 1)
    encoder = ResNet18Encoder(288)
    shortcut = encoder.trunk[2].shortcut[0]  # layer2's first block
    assert shortcut.kernel_size == (2, 2) and shortcut.stride == (2, 2)
    assert encoder.stem[0].in_channels == 12
    with pytest.raises(ValueError, match="too small"):
        final_layer_plan(32)


def test_a_2x2_state_keeps_the_max_pool_at_64_px():
    """The mini scale's grid: the stem's max pool stays, so every layer after it runs on a
    quarter of the pixels that the 4 x 4 state at 64 px needs."""
    assert final_layer_plan(64) == (False, 1, 1)
    assert final_layer_plan(64, grid=2) == (True, 1, 1)
    pooled, unpooled = ResNet18Encoder(64, grid=2), ResNet18Encoder(64)
    assert isinstance(pooled.stem[-1], torch.nn.MaxPool2d) and not isinstance(unpooled.stem[-1], torch.nn.MaxPool2d)
