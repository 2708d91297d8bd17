"""The frozen encoder's inference runtimes: OpenVINO gives torch's features, and ``auto`` picks it where it is installed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.model import AffordanceModel, EncoderVariant
from ia_bench.affordance.runtime import resolve_runtime

TOLERANCE = 1e-4  # of the features' largest magnitude: fp32 kernels that sum in another order (measured: ~1e-7)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    model = AffordanceModel(64, EncoderVariant(state_grid=2, conditional_lane=True))
    for module in model.modules():  # batch norms with statistics of their own, as a trained encoder's
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    return model.eval()


def test_openvino_features_and_heads_match_torchs(model):
    pytest.importorskip("openvino")
    stacks = np.random.default_rng(0).integers(0, 256, (5, 4, 64, 64, 3), dtype=np.uint8)
    reference, fast = FrozenEncoder(model), FrozenEncoder(model, runtime="openvino")
    assert fast.runtime == "openvino" and reference.runtime == "torch"
    expected, got = reference.features(stacks), fast.features(stacks, batch_size=2)  # OpenVINO takes any batch size
    assert got.shape == expected.shape == (5, 2048)
    assert np.abs(got - expected).max() <= TOLERANCE * np.abs(expected).max()
    commands = np.array([0, 1, 2, 3, 4])
    for mine, theirs in zip(fast.affordances(stacks, commands), reference.affordances(stacks, commands)):
        assert mine.keys() == theirs.keys()
        assert all(mine[k] == pytest.approx(theirs[k], rel=1e-3, abs=1e-4) for k in mine)


def test_auto_takes_openvino_where_it_is_installed_and_torch_on_a_gpu(monkeypatch):
    monkeypatch.setattr("ia_bench.affordance.runtime.openvino_installed", lambda: True)
    assert resolve_runtime("auto") == "openvino" and resolve_runtime("auto", "cuda") == "torch"
    monkeypatch.setattr("ia_bench.affordance.runtime.openvino_installed", lambda: False)
    assert resolve_runtime("auto") == "torch"
    with pytest.raises(ValueError, match="'openvino' needs OpenVINO, which is not installed"):
        resolve_runtime("openvino")
