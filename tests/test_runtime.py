"""The frozen encoder's inference runtimes: OpenVINO gives torch's features, ``auto`` picks it where it is installed,
and the int8 encoder is quantized reproducibly near them."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from ia_bench import sealed
from ia_bench.affordance import runtime as runtime_module
from ia_bench.affordance.features import FrozenEncoder, frozen_encoder
from ia_bench.affordance.model import AffordanceModel, EncoderVariant, frames_tensor
from ia_bench.affordance.runtime import quantize, quantized_path, resolve_runtime
from ia_bench.affordance.train import save_model
from ia_bench.config import ConfigError
from ia_bench.rl.spec import AgentSpec
from ia_bench.sealed import CorruptFile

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


INT8_TOLERANCE = 0.1  # relative RMS error of the int8 features (measured 0.032 on a trained mini encoder's own frames)


def test_the_int8_encoder_is_quantized_reproducibly_sealed_and_near_fp32(model, tmp_path):
    pytest.importorskip("nncf")
    checkpoint = tmp_path / "encoder" / "checkpoint.pt"
    checkpoint.parent.mkdir()
    save_model(checkpoint, model)
    rng = np.random.default_rng(0)
    calibration, stacks = (rng.integers(0, 256, (n, 4, 64, 64, 3), dtype=np.uint8) for n in (32, 6))
    xml = quantize(model.encoder, frames_tensor(calibration, 4).numpy(), quantized_path(checkpoint))
    assert (
        xml == checkpoint.parent / "openvino-int8" / "model.xml"
        and sealed.verify(xml)
        and sealed.verify(xml.with_suffix(".bin"))
    )
    int8, fp32 = (
        frozen_encoder(checkpoint, "int8").features(stacks),
        frozen_encoder(checkpoint, "fp32").features(stacks),
    )
    assert np.sqrt(((int8 - fp32) ** 2).mean() / (fp32**2).mean()) <= INT8_TOLERANCE
    assert not np.array_equal(int8, fp32)  # quantized indeed
    again = quantize(model.encoder, frames_tensor(calibration, 4).numpy(), tmp_path / "again" / "model.xml")
    # the same model
    assert np.array_equal(FrozenEncoder(checkpoint, runtime="openvino", quantized=again).features(stacks), int8)
    xml.with_suffix(".bin").write_bytes(xml.with_suffix(".bin").read_bytes()[:-64])
    with pytest.raises(CorruptFile, match="model.bin"):
        frozen_encoder(checkpoint, "int8")
    with pytest.raises(ConfigError, match="rl.encoder_precision: 'int8' runs on OpenVINO"):
        AgentSpec.from_dict({"encoder_precision": "int8", "encoder_runtime": "torch"})


def test_a_frozen_encoder_is_built_once_per_process_until_its_checkpoint_is_replaced(model, tmp_path):
    checkpoint = tmp_path / "checkpoint.pt"
    save_model(checkpoint, model)
    first = frozen_encoder(checkpoint, "fp32")
    assert frozen_encoder(tmp_path / "." / "checkpoint.pt", "fp32") is first  # the same file, however named
    assert frozen_encoder(checkpoint, "bf16") is not first
    other = AffordanceModel(64, EncoderVariant(state_grid=2, conditional_lane=True)).eval()
    save_model(checkpoint, other)
    stacks = np.random.default_rng(0).integers(0, 256, (2, 4, 64, 64, 3), dtype=np.uint8)
    replaced = frozen_encoder(checkpoint, "fp32")
    assert replaced is not first
    np.testing.assert_array_equal(replaced.features(stacks), FrozenEncoder(other).features(stacks))


@pytest.mark.parametrize(
    ("native", "quantizable", "runtime", "expected"),
    [
        (True, True, "auto", "bf16"),
        (False, True, "auto", "int8"),
        (False, True, "torch", "fp32"),
        (False, False, "auto", "fp32"),
    ],
)
def test_the_frozen_encoders_auto_is_int8_where_openvino_quantizes_and_the_cpu_has_no_bf16(
    monkeypatch, native, quantizable, runtime, expected
):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(runtime_module, "quantization_installed", lambda: quantizable)
    spec = AgentSpec(encoder_precision="auto", encoder_runtime=runtime, device="cpu")
    assert spec.encoder_precision == expected and spec.key()["encoder_precision"] == expected  # held resolved
    assert AgentSpec(encoder_precision="fp32", device="cpu").encoder_precision == "fp32"  # a setting by name as set


@pytest.mark.parametrize("set_by_user, expected", [(None, "1"), ("0", "0")])
def test_openvinos_telemetry_is_off_unless_the_environment_says_otherwise(set_by_user, expected):
    environment = {k: v for k, v in os.environ.items() if k != "OPENVINO_TELEMETRY_OPTOUT"}
    if set_by_user is not None:
        environment["OPENVINO_TELEMETRY_OPTOUT"] = set_by_user
    code = "import os, ia_bench.affordance.runtime; print(os.environ['OPENVINO_TELEMETRY_OPTOUT'])"
    done = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == expected
