"""The implicit affordances: a frozen encoder maps uint8 frame stacks to (B, S) features (S = 8192 at the paper's grid).

Used by RL, by evaluation and by the probes (``ia_bench.affordance.probes``), which measure,
before any RL, what each encoder variant's features know.
"""

from __future__ import annotations

import contextlib
import copy
import functools
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ia_bench import sealed
from ia_bench.affordance.model import (
    LIGHT_RANGE_M,
    ROTATION_SCALE,
    AffordanceModel,
    frames_tensor,
)
from ia_bench.affordance.runtime import (
    INT8,
    OpenVinoModule,
    quantized_path,
    resolve_runtime,
)
from ia_bench.affordance.train import load_model
from ia_bench.precision import PRECISIONS
from ia_bench.vocab import LightState


def frozen_encoder(
    checkpoint: str | Path, precision: str, runtime: str = "torch", device: str = "cpu"
) -> FrozenEncoder:
    """The frozen encoder saved at ``checkpoint`` in ``precision``: fp32 or bf16 in ``runtime``, or
    int8, its quantized model beside it (``runtime.quantized_path``) on OpenVINO.

    Built once per process for the same files (``sealed.identity``: a file replaced or rewritten
    is built anew): a job's in-process actors and its evaluation's policies each ask for it, and
    each build loads the checkpoint and compiles it for OpenVINO (0.8-1.0 s of an AVX2 core for
    the smoke job's encoder, three times in its one process)."""
    checkpoint = Path(checkpoint).resolve()
    files = [checkpoint, *(quantized_path(checkpoint).with_suffix(s) for s in (".xml", ".bin") if precision == INT8)]
    with contextlib.suppress(FileNotFoundError):  # a missing file: FrozenEncoder's error, not cached
        return _built(tuple(sealed.identity(f) for f in files), precision, runtime, device)
    return _build(checkpoint, precision, runtime, device)


@functools.lru_cache(maxsize=2)
def _built(files: tuple[tuple, ...], precision: str, runtime: str, device: str) -> FrozenEncoder:
    return _build(Path(files[0][0]), precision, runtime, device)


def _build(checkpoint: Path, precision: str, runtime: str, device: str) -> FrozenEncoder:
    if precision == INT8:
        return FrozenEncoder(checkpoint, None, "openvino", device, quantized=quantized_path(checkpoint))
    return FrozenEncoder(checkpoint, PRECISIONS[precision], runtime, device)


class FrozenEncoder:
    """``dtype`` None: float32; ``torch.bfloat16``: a bfloat16 copy of the encoder's weights in
    channels-last layout. A bf16 autocast re-casts every weight at every call, and oneDNN's
    bf16 convolutions want channels last: measured with the mini `all` encoder at 96x96 on 2
    cores, 18.3 against 29.3 ms for a batch of 2 and 218 against 324 ms for 64, its features
    within 0.0625 of the autocast's (2 bf16 steps at their largest, 4.6; fp32: within 0.046).
    ``runtime``: the encoder's inference in torch or OpenVINO (``ia_bench.affordance.runtime``;
    ``auto``: OpenVINO where installed); the heads and the decoder always run in torch, on
    ``device`` (cpu or cuda), as the torch encoder does."""

    def __init__(
        self,
        model: AffordanceModel | str | Path,
        dtype: torch.dtype | None = None,
        runtime: str = "torch",
        device: str = "cpu",
        quantized: Path | None = None,
    ):
        self.model = load_model(Path(model))[0] if not isinstance(model, AffordanceModel) else model.eval()
        self.model.to(device)
        self.device = device
        encoder = self.model.encoder.eval().requires_grad_(False)
        self.runtime = resolve_runtime(runtime, device)
        if quantized is not None and self.runtime != "openvino":
            raise ValueError(f"a quantized encoder ({quantized}) runs on OpenVINO, not {self.runtime}")
        self._openvino = None
        if self.runtime == "openvino":
            shape = (3 * self.model.variant.frames_in, self.model.resolution, self.model.resolution)
            self._openvino = OpenVinoModule(quantized or encoder, shape, bf16=dtype == torch.bfloat16)
        elif dtype is not None:  # a copy: the model (and a caller's training of it) keeps its float32 weights
            encoder = copy.deepcopy(encoder).to(dtype=dtype, memory_format=torch.channels_last)
        self.encoder, self.dtype = encoder, dtype
        self.frames_in = self.model.variant.frames_in
        self.state_size = self.model.encoder.state_size

    def _encode(self, stacks: np.ndarray) -> torch.Tensor:
        """uint8 stacks -> the encoder's state (B, 512, g, g), in ``dtype`` (float32 from OpenVINO)."""
        x = frames_tensor(stacks, self.frames_in)
        if self._openvino is not None:
            return torch.from_numpy(self._openvino(x.numpy()))
        x = x.to(self.device)
        if self.dtype is not None:
            x = x.to(dtype=self.dtype, memory_format=torch.channels_last)
        return self.encoder(x)

    @torch.no_grad()
    def features(self, stacks: np.ndarray, batch_size: int = 64, progress: str | None = None) -> np.ndarray:
        """stacks (B, K, H, W, 3) uint8, oldest frame first -> features (B, S) float32;
        with ``progress``, a progress bar of that name (a whole dataset split takes minutes)."""
        # filled in place: in memory once (86k frames: 2.8 GB)
        out = np.empty((len(stacks), self.state_size), np.float32)
        for start in tqdm(
            range(0, len(stacks), batch_size), desc=progress, unit="batch", leave=False, disable=progress is None
        ):
            out[start : start + batch_size] = (
                self._encode(stacks[start : start + batch_size]).flatten(1).float().cpu().numpy()
            )  # flatten: (C, H, W) whatever the layout
        return out

    @torch.no_grad()
    def current_labels(self, stacks: np.ndarray, batch_size: int = 64, progress: str | None = None) -> np.ndarray:
        """stacks (B, K, H, W, 3) uint8 -> the segmentation decoder's labels of the current
        frame (B, H, W) uint8, SemanticClass values: what the decoder sees, which the probes
        compare with what a linear probe reads of the features. The whole model, in float32 or
        under ``dtype``'s autocast (the decoder has no low-precision copy)."""
        if not self.model.variant.segmentation:
            raise ValueError(f"the {self.model.variant.name!r} encoder has no segmentation decoder")
        out = np.empty((len(stacks), self.model.resolution, self.model.resolution), np.uint8)
        for start in tqdm(
            range(0, len(stacks), batch_size), desc=progress, unit="batch", leave=False, disable=progress is None
        ):
            frames = frames_tensor(stacks[start : start + batch_size], self.frames_in).to(self.device)
            with torch.autocast(self.device, dtype=self.dtype, enabled=self.dtype is not None):
                masks = self.model.segment(frames)  # (b, masks, 6, H, W) logits, oldest first: the current frame's last
            out[start : start + batch_size] = masks[:, -1].argmax(1).cpu().numpy()
        return out

    @torch.no_grad()
    def affordances(self, stacks: np.ndarray, commands: np.ndarray | None = None) -> list[dict]:
        """stacks (B, K, H, W, 3) uint8 and their navigation commands (B,), which conditional
        lane heads read -> the FC heads' affordances of each, in SI units (the keys of
        ``info["affordances"]`` that ``ia_bench.env.affordance_vector`` reads; without a
        light, as the world gives it: the light's range). The heads predict no obstacle: its
        distance is infinite (nothing within the horizon)."""
        state = self._encode(stacks).to(self.device)
        command = None if commands is None else torch.as_tensor(np.asarray(commands, np.int64), device=self.device)
        with torch.autocast(self.device, dtype=self.dtype, enabled=self.dtype is not None):
            out = {k: v.float().cpu() for k, v in self.model.fc_heads(state, command).items()}
        present, green, inside = (out[k].argmax(1).numpy() for k in ("light_presence", "light_state", "intersection"))
        regression = out["regression"].numpy()
        return [
            {
                "light_present": float(present[i]),
                "light_state": (LightState.GREEN if green[i] else LightState.RED) if present[i] else -1,
                "light_distance": float(regression[i, 0] if present[i] else 1.0) * LIGHT_RANGE_M,
                "in_intersection": float(inside[i]),
                "lateral_distance": float(regression[i, 1]),
                "rotation": float(regression[i, 2]) * ROTATION_SCALE,
                "obstacle_distance": np.inf,
            }
            for i in range(len(stacks))
        ]
