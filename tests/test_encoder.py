"""The ResNet-18 encoder keeps the paper's 512 x 4 x 4 state at every supported resolution."""

from __future__ import annotations

import pytest
import torch

from ia_bench.affordance.encoder import ResNet18Encoder, final_layer_plan
from ia_bench.camera.spec import SUPPORTED_RESOLUTIONS


@pytest.mark.parametrize("resolution", SUPPORTED_RESOLUTIONS)
@pytest.mark.parametrize("shortcut_kernel", [1, 2])
def test_state_is_512x4x4(resolution, shortcut_kernel):
    torch.manual_seed(0)
    encoder = ResNet18Encoder(resolution, frames=4, shortcut_kernel=shortcut_kernel).eval()
    with torch.no_grad():
        state = encoder(torch.rand(2, 12, resolution, resolution))
    assert state.shape == (2, 512, 4, 4) and state.flatten(1).shape[1] == 8192


def test_the_paper_size_uses_the_papers_final_layer():
    assert final_layer_plan(288) == (True, 2, 2)  # 9 x 9 -> Conv(k2, s2) -> 4 x 4, as in the paper
    assert final_layer_plan(96) == (False, 3, 1)
    encoder = ResNet18Encoder(288)
    shortcut = encoder.trunk[2].shortcut[0]  # layer2's first block
    assert shortcut.kernel_size == (2, 2) and shortcut.stride == (2, 2)
    assert encoder.stem[0].in_channels == 12
    with pytest.raises(ValueError, match="too small"):
        final_layer_plan(32)
