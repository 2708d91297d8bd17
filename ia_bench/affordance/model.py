"""The encoder with its training heads, and the supervised loss with the paper's variants.

Heads on the 512 x g x g state (g = 4, the paper's; only the encoder is kept for RL, but for the ``predicted``
torso, which reads the FC heads' outputs):

* a semantic decoder - nearest-neighbour upsampling back through the trunk's grid sizes,
  two 3x3 conv + BatchNorm per step, no skip connections (``unet_skip`` adds them) - that
  predicts the 6-class masks of the input frames (or of the current one);
* fully connected heads with one hidden layer of 1024 on the flattened state: traffic-light
  presence and state (red/green), distance to the stop line, in-intersection, lateral
  distance and rotation of the current frame (with ``conditional_lane``, one lateral distance
  and rotation per navigation command, the frame's command picking its pair).

Loss: cross-entropy for the masks and the classes, smooth L1 for the regressions; weight 10
on the traffic-light terms, 1 on the others (the lateral term's is a field: the mini scale
raises it). Variants switch terms off or change what goes in and out: one training path, no
copies.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ia_bench.affordance.encoder import STATE_CHANNELS, STATE_GRID, ResNet18Encoder
from ia_bench.config import check_field, identity_fields, preset, spec_from_dict
from ia_bench.vocab import ENCODER_TORSOS, RL_TORSOS, Command, SemanticClass

CLASSES = len(SemanticClass)
LIGHT_RANGE_M = 45.0  # distances are regressed as a fraction of the light range
ROTATION_SCALE = 0.5  # rad: rotations are regressed in these units
LATER_FIELDS = (
    "lateral_weight",
    "conditional_lane",
    "state_grid",
)  # EncoderVariant's fields added after the first encoders were trained


@dataclass(frozen=True)
class EncoderVariant:
    """The ``encoder`` config group: which losses train the encoder, what goes in and out."""

    name: str = "all"
    train: bool = True  # False: "random", frozen random weights
    segmentation: bool = True  # False: "noseg"
    light_state: bool = True  # False: "notl"
    frames_in: int = 4  # 1: "one_in_one_out"
    masks_out: int = 4  # 1: "one_in_one_out", "four_in_one_out"
    skip: bool = False  # True: "unet_skip"
    shortcut_kernel: int = 2  # 2: the paper's downsampling shortcuts; 1: the authors' release
    light_weight: float = 10.0
    # The lateral-distance term's weight (the paper's: 1). At the mini scale's few thousand
    # updates, 1 leaves the lateral head and the features near the median guess (a lateral
    # offset moves a 96 px view by ~1.5 px per metre); see the mini scale.
    lateral_weight: float = 1.0
    # True: the lateral-distance and rotation heads have one output pair per navigation command
    # and the frame's command picks it, as CAL's conditional affordances (Sauer et al. 2018), a
    # control for the ``predicted`` torso, not the paper's. Inside an intersection the labels
    # are relative to the route's connector, which the image alone does not tell: measured on
    # the mini all-weather `all` encoder's validation frames, its unconditioned heads there
    # did no better than each command's constant guess.
    conditional_lane: bool = False
    # The state's grid, 512 x g x g features: the paper's 4, or 2, which keeps the stem's max
    # pool at 64 px (``ia_bench.affordance.encoder``): the mini scale's, for a CPU's RL loop.
    state_grid: int = STATE_GRID
    # "frozen": RL reads this encoder's features; "predicted": its heads' affordances; else no
    # supervised phase: the ground truth ("explicit") or RL from pixels (Figure 7)
    rl_torso: str = "frozen"

    @property
    def supervised(self) -> bool:
        """Whether the variant has a supervised phase (an encoder to pretrain)."""
        return self.rl_torso in ENCODER_TORSOS

    def trained_by(self) -> dict:
        """What makes the trained encoder: every field but how RL reads it (``rl_torso``), so
        the cache key and the checkpoint's architecture check ignore it; the fields added after
        the first encoders were trained only where they differ from their defaults, so that
        those encoders keep their keys and their checkpoints load."""
        return {k: v for k, v in identity_fields(self, LATER_FIELDS).items() if k != "rl_torso"}

    @classmethod
    def from_dict(cls, data: dict, where: str = "encoder") -> EncoderVariant:
        return spec_from_dict(cls, dict(data), where)

    @classmethod
    def preset(cls, name: str) -> EncoderVariant:
        """A variant of ``conf/encoder/`` by name."""
        return cls.from_dict(preset("encoder", name))

    def validate(self, where: str = "encoder") -> None:
        check_field(self.frames_in in (1, 4), where, "frames_in", "must be 1 or 4")
        check_field(
            self.masks_out in (1, self.frames_in), where, "masks_out", f"must be 1 or frames_in ({self.frames_in})"
        )
        check_field(self.shortcut_kernel in (1, 2), where, "shortcut_kernel", "must be 1 (release) or 2 (paper)")
        check_field(self.light_weight > 0, where, "light_weight", "must be > 0")
        check_field(self.lateral_weight > 0, where, "lateral_weight", "must be > 0")
        check_field(self.rl_torso in RL_TORSOS, where, "rl_torso", f"must be one of {list(RL_TORSOS)}")
        check_field(self.state_grid in (1, 2, 3, 4), where, "state_grid", "must be 1 to 4 (the paper's: 4)")


def frames_tensor(images, frames_in: int) -> torch.Tensor:
    """uint8 stacks (B, K, H, W, 3), oldest first -> the model's input (B, 3 * frames_in, H, W)
    in [0, 1], keeping the last ``frames_in`` frames."""
    images = torch.as_tensor(images[:, -frames_in:])
    b, k, h, w, _ = images.shape
    return images.permute(0, 1, 4, 2, 3).reshape(b, 3 * k, h, w).float().div_(255.0)


def _mlp(inputs: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, 1024), nn.ReLU(inplace=True), nn.Linear(1024, outputs))


class Decoder(nn.Module):
    """State (B, 512, g, g) -> masks logits (B, masks, 6, H, W), upsampling through ``sizes``."""

    def __init__(self, sizes: list[int], skips: list[int] | None, masks: int):
        super().__init__()
        widths = [STATE_CHANNELS, 256, 128, 64, 32, 32, 32][: len(sizes) + 1]
        self.sizes, self.masks = sizes, masks
        skips = (skips or []) + [0] * (len(sizes) - len(skips or []))
        self.steps = nn.ModuleList(
            nn.Sequential(
                nn.Conv2d(widths[i] + skips[i], widths[i + 1], 3, padding=1, bias=False),
                nn.BatchNorm2d(widths[i + 1]),
                nn.ReLU(inplace=True),
                nn.Conv2d(widths[i + 1], widths[i + 1], 3, padding=1, bias=False),
                nn.BatchNorm2d(widths[i + 1]),
                nn.ReLU(inplace=True),
            )
            for i in range(len(sizes))
        )
        self.out = nn.Conv2d(widths[len(sizes)], masks * CLASSES, 1)

    def forward(self, state: torch.Tensor, skips: list[torch.Tensor] | None = None) -> torch.Tensor:
        x = state
        for i, (size, step) in enumerate(zip(self.sizes, self.steps)):
            x = F.interpolate(x, size=(size, size), mode="nearest")
            if skips is not None and i < len(skips):
                x = torch.cat([x, skips[i]], dim=1)
            x = step(x)
        logits = self.out(x)  # (B, masks * 6, H, W)
        return logits.view(logits.shape[0], self.masks, CLASSES, *logits.shape[-2:])


class AffordanceModel(nn.Module):
    def __init__(self, resolution: int, variant: EncoderVariant):
        super().__init__()
        variant.validate()
        self.variant, self.resolution = variant, resolution
        self.encoder = ResNet18Encoder(resolution, variant.frames_in, variant.shortcut_kernel, variant.state_grid)
        sizes = self._trunk_sizes()  # grid after layer4, layer3, layer2, layer1, stem, and the input
        skip_channels = [512, 256, 128, 64] if variant.skip else None
        self.decoder = Decoder(sizes, skip_channels, variant.masks_out)
        features = self.encoder.state_size
        self.light_presence, self.light_state, self.intersection = (
            _mlp(features, 2),
            _mlp(features, 2),
            _mlp(features, 2),
        )
        # light distance, then lateral distance and rotation (a pair per command where conditional)
        self.regression = _mlp(features, 1 + 2 * (len(Command) if variant.conditional_lane else 1))

    def _trunk_sizes(self) -> list[int]:
        with torch.no_grad():
            x = torch.zeros(1, 3 * self.variant.frames_in, self.resolution, self.resolution)
            x = self.encoder.stem(x)
            grids = [x.shape[-1]]
            for block in range(0, 8, 2):
                x = self.encoder.trunk[block + 1](self.encoder.trunk[block](x))
                grids.append(x.shape[-1])
        return [grids[4], grids[3], grids[2], grids[1], grids[0], self.resolution]

    def forward(self, frames: torch.Tensor, command: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """frames: (B, 3 * frames_in, H, W) float in [0, 1]; command (B,) long, the frames'
        navigation commands, which only ``conditional_lane`` heads read."""
        state, skips = self._state(frames)
        return {"masks": self.decoder(state, skips), **self.fc_heads(state, command)}

    def segment(self, frames: torch.Tensor) -> torch.Tensor:
        """frames -> the decoder's masks logits (B, masks, 6, H, W), without the FC heads."""
        return self.decoder(*self._state(frames))

    def _state(self, frames: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor] | None]:
        """The encoder's state (B, 512, g, g), and the trunk's outputs for ``unet_skip``."""
        skips = None
        if self.variant.skip:
            x = self.encoder.stem(frames)
            outs = []
            for block in range(0, 8, 2):
                x = self.encoder.trunk[block + 1](self.encoder.trunk[block](x))
                outs.append(x)
            state = self.encoder.to_state(x)
            skips = outs[::-1]  # layer4, layer3, layer2, layer1
        else:
            state = self.encoder(frames)
        return state, skips

    def fc_heads(self, state: torch.Tensor, command: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The fully connected heads on the state (B, 512, g, g): logits (B, 2) for light
        presence, light state (red, green) and in-intersection; ``regression`` (B, 3): light
        distance / LIGHT_RANGE_M, lateral distance (m), rotation / ROTATION_SCALE, the last two
        those of ``command`` (B,) where the lane heads are conditional."""
        flat = state.flatten(1)  # (B, S): S = 8192 at the paper's grid
        regression = self.regression(flat)  # (B, 3), or (B, 1 + 2C) conditional
        if self.variant.conditional_lane:
            if command is None:
                raise ValueError(
                    f"the {self.variant.name!r} encoder's lane heads are conditional: they need the frames' commands"
                )
            pairs = regression[:, 1:].unflatten(1, (len(Command), 2))  # (B, C, 2): each command's lateral, rotation
            regression = torch.cat(
                [regression[:, :1], pairs[torch.arange(len(flat), device=flat.device), command]], dim=1
            )  # (B, 3)
        return {
            "light_presence": self.light_presence(flat),
            "light_state": self.light_state(flat),
            "intersection": self.intersection(flat),
            "regression": regression,
        }


def affordance_loss(
    out: dict[str, torch.Tensor],
    batch: dict[str, torch.Tensor],
    variant: EncoderVariant,
    class_weights: torch.Tensor | None = None,
    light_state_weights: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Each term of the supervised loss, and their weighted sum under ``"total"``.

    batch: labels (B, masks, H, W) long, light_present / light_green / in_intersection (B,)
    long, light_distance / lateral_distance / rotation (B,) float (SI units). class_weights
    (6,): the segmentation cross-entropy's per-class weights (a weighted mean over pixels);
    light_state_weights (2,): the light-state cross-entropy's (red, green) weights (a weighted
    mean over the frames with a light); None: plain cross-entropy, the paper's.
    """
    present = batch["light_present"].bool()
    terms: dict[str, torch.Tensor] = {}
    if variant.segmentation:
        logits = out["masks"].flatten(0, 1)  # (B * masks, 6, H, W)
        terms["segmentation"] = F.cross_entropy(logits, batch["labels"].flatten(0, 1), weight=class_weights)
    terms["light_presence"] = variant.light_weight * F.cross_entropy(out["light_presence"], batch["light_present"])
    if variant.light_state and present.any():
        terms["light_state"] = variant.light_weight * F.cross_entropy(
            out["light_state"][present], batch["light_green"][present], weight=light_state_weights
        )
    if present.any():
        distance = out["regression"][present, 0]
        terms["light_distance"] = variant.light_weight * F.smooth_l1_loss(
            distance, batch["light_distance"][present] / LIGHT_RANGE_M
        )
    terms["intersection"] = F.cross_entropy(out["intersection"], batch["in_intersection"])
    terms["lateral"] = variant.lateral_weight * F.smooth_l1_loss(out["regression"][:, 1], batch["lateral_distance"])
    terms["rotation"] = F.smooth_l1_loss(out["regression"][:, 2], batch["rotation"] / ROTATION_SCALE)
    terms["total"] = sum(terms.values())
    return terms
