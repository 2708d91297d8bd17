"""Where the frozen encoder runs its inference: torch, or OpenVINO's CPU plugin.

The actors encode every frame stack they see, so the encoder's inference is most of an actor's
time. OpenVINO compiles the frozen ResNet-18 once (batch norms folded, fused kernels) and on the
CPUs here runs it about twice as fast as torch: the mini scale's 64 px, 2 x 2 encoder on one AVX2
core took 5.5 ms a frame against 9.8 (a batch of 8, ``python -m ia_bench.bench rl``), its
features within 2e-7 of torch's (measured 2026-12-19). torch stays the fallback, and the only
runtime on a GPU. ``auto`` takes OpenVINO where it is installed and the encoder runs on the CPU.

``int8``: the encoder quantized once by NNCF's post-training quantization on frame stacks of
its own dataset (:func:`quantize`), kept sealed in the encoder's cache folder
(:func:`quantized_path`) and run by OpenVINO.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ia_bench import sealed
from ia_bench.precision import AUTO, resolve_precision

# OpenVINO and NNCF send a telemetry event over HTTPS, from a thread, at each model conversion: a
# fresh SSL context each time (the certificate bundle parsed) and a DNS lookup that an offline
# machine waits out. Measured on a CARLA-benchmark smoke job (2 AVX2 cores): 21% of its CPU
# samples, its CPU time 57-68 s without against 75-84 s with. Off, unless the environment says.
os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")

RUNTIMES = ("torch", "openvino")
DEVICES = ("cpu", "cuda")
INSTALL = "pip install -e '.[openvino]'"
INT8 = "int8"  # an encoder precision of OpenVINO's only: the quantized model beside the checkpoint
QUANTIZED = "openvino-int8"  # in an encoder's cache folder: its int8 model (model.xml, model.bin), sealed
CALIBRATION_STACKS = 256  # frame stacks that calibrate the quantization (NNCF's default subset is 300)


def check_device(device: str) -> None:
    """A ValueError naming what is wrong with ``device`` (cpu, cuda or auto) on this machine."""
    if device not in (*DEVICES, AUTO):
        raise ValueError(f"must be one of {[*DEVICES, AUTO]}, got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            "'cuda', but torch sees no CUDA GPU here (torch.cuda.is_available() is False): use 'cpu' or 'auto'"
        )


def resolve_device(device: str) -> str:
    """``auto``: the GPU where torch sees one, else the CPU."""
    check_device(device)
    if device != AUTO:
        return device
    return "cuda" if torch.cuda.is_available() else "cpu"


def openvino_installed() -> bool:
    return importlib.util.find_spec("openvino") is not None


def quantization_installed() -> bool:
    return openvino_installed() and importlib.util.find_spec("nncf") is not None


def check_runtime(runtime: str, device: str = "cpu") -> None:
    """A ValueError naming what is wrong with ``runtime`` on ``device``, before any work."""
    if runtime not in (*RUNTIMES, AUTO):
        raise ValueError(f"must be one of {[*RUNTIMES, AUTO]}, got {runtime!r}")
    if runtime == "openvino" and not openvino_installed():
        raise ValueError(f"'openvino' needs OpenVINO, which is not installed: {INSTALL} (or 'torch', or 'auto')")
    if runtime == "openvino" and device != "cpu":
        raise ValueError(f"'openvino' runs the encoder on the CPU; on {device!r} use 'torch' (or 'auto')")


def resolve_runtime(runtime: str, device: str = "cpu") -> str:
    """``auto``: OpenVINO where it is installed and the device is the CPU, else torch."""
    check_runtime(runtime, device)
    if runtime != AUTO:
        return runtime
    return "openvino" if device == "cpu" and openvino_installed() else "torch"


def resolve_encoder_precision(precision: str, device: str, runtime: str) -> str:
    """A frozen encoder's ``auto``: bf16 where the hardware computes in it (``resolve_precision``);
    else, on a CPU, int8 where OpenVINO runs the encoder and NNCF can quantize it (on one AVX2
    core 2.9x torch's fp32, its features within a relative RMS error of 3.2%: measured
    2026-12-20); else fp32. Any other setting as it is."""
    resolved = resolve_precision(precision, device)
    if precision == AUTO and resolved == "fp32" and device == "cpu" and runtime != "torch" and quantization_installed():
        return INT8
    return resolved


def quantized_path(checkpoint: str | Path) -> Path:
    """Where the int8 model of the encoder saved at ``checkpoint`` lies (beside it)."""
    return Path(checkpoint).parent / QUANTIZED / "model.xml"


def _converted(module: nn.Module, shape: tuple[int, ...]):
    import openvino as ov

    with torch.no_grad(), warnings.catch_warnings():
        # the trunk's odd-size pad branches on the frame's size, fixed for an encoder: the trace holds for it
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        return ov.convert_model(module.eval(), example_input=torch.zeros(2, *shape), input=[(-1, *shape)])


def quantize(module: nn.Module, calibration: np.ndarray, xml: Path) -> Path:
    """``module`` quantized to int8 by NNCF on ``calibration`` (N, *shape) float32 inputs, saved
    sealed at ``xml`` (with its ``.bin``): written aside, then moved in, the ``.xml`` last."""
    import nncf
    import openvino as ov

    model = _converted(module, calibration.shape[1:])
    batches = [calibration[i : i + 8] for i in range(0, len(calibration), 8)]
    # NNCF's subset counts the dataset's items, here batches of 8: every stack is calibrated on
    quantized = nncf.quantize(model, nncf.Dataset(batches), subset_size=len(batches))
    xml.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=xml.parent) as tmp:
        ov.save_model(quantized, Path(tmp) / xml.name, compress_to_fp16=False)
        for name in (xml.with_suffix(".bin").name, xml.name):
            sealed.write(xml.parent / name, lambda dst, name=name: shutil.copyfile(Path(tmp) / name, dst))
    return xml


class OpenVinoModule:
    """A frozen torch module compiled by OpenVINO for float32 inputs of shape (any batch, *shape),
    or a saved (quantized) OpenVINO model, verified: numpy in, numpy out. ``bf16``: OpenVINO's
    bfloat16 inference, where the CPU computes in it."""

    def __init__(
        self, module: nn.Module | Path, shape: tuple[int, ...], bf16: bool = False, threads: int | None = None
    ):
        import openvino as ov

        if isinstance(module, Path):
            sealed.verify(module.with_suffix(".bin"))
            model = ov.Core().read_model(sealed.verify(module))
        else:
            model = _converted(module, shape)
        # One request at a time, on the threads this process has, left to the OS scheduler: OpenVINO
        # pins its threads by default, and two actor processes' then share one core (measured: 2
        # actors of 4 envs beside a learner on 2 cores ran 99 env steps/s, as 1 actor of 8 does).
        config = {
            "INFERENCE_NUM_THREADS": threads or torch.get_num_threads(),
            "INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32",
            "PERFORMANCE_HINT": "LATENCY",
            "ENABLE_CPU_PINNING": False,
        }
        self.compiled = ov.Core().compile_model(model, "CPU", config)
        self.request = self.compiled.create_infer_request()
        self.output = self.compiled.output(0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x (B, *shape) float32 -> the module's output (B, ...) float32 (a copy: the request reuses its buffers)."""
        return np.array(self.request.infer({0: np.ascontiguousarray(x, np.float32)})[self.output])
