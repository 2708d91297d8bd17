"""The implicit affordances: a frozen encoder maps uint8 frame stacks to (B, 8192) features.

Used by RL and by evaluation; also by the probes, which measure, before any RL, what each
encoder variant's features know: linear classifiers for the traffic-light state and for an
obstacle ahead, reported as balanced accuracy on the validation split.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ia_bench.affordance.model import LIGHT_RANGE_M, ROTATION_SCALE, AffordanceModel, frames_tensor
from ia_bench.affordance.train import load_model
from ia_bench.vocab import LightState

OBSTACLE_AHEAD_M = 15.0


class FrozenEncoder:
    def __init__(self, model: AffordanceModel | str | Path, dtype: torch.dtype | None = None):
        self.model = load_model(Path(model))[0] if not isinstance(model, AffordanceModel) else model.eval()
        self.encoder = self.model.encoder.eval().requires_grad_(False)
        self.frames_in = self.model.variant.frames_in
        self.dtype = dtype  # e.g. torch.bfloat16 for reduced-precision inference on CPU

    @torch.no_grad()
    def features(self, stacks: np.ndarray, batch_size: int = 64, progress: str | None = None) -> np.ndarray:
        """stacks (B, K, H, W, 3) uint8, oldest frame first -> features (B, 8192) float32;
        with ``progress``, a progress bar of that name (a whole dataset split takes minutes)."""
        out = []
        for start in tqdm(range(0, len(stacks), batch_size), desc=progress, unit="batch", leave=False, disable=progress is None):
            x = frames_tensor(stacks[start:start + batch_size], self.frames_in)
            with torch.autocast("cpu", dtype=self.dtype, enabled=self.dtype is not None):
                out.append(self.encoder(x).flatten(1).float())
        return torch.cat(out).numpy()

    @torch.no_grad()
    def affordances(self, stacks: np.ndarray) -> list[dict]:
        """stacks (B, K, H, W, 3) uint8 -> the FC heads' affordances of each, in SI units (the
        keys of ``info["affordances"]`` that ``ia_bench.env.affordance_vector`` reads; without a
        light, as the world gives it: the light's range). The heads predict no obstacle: its
        distance is infinite (nothing within the horizon)."""
        x = frames_tensor(stacks, self.frames_in)
        with torch.autocast("cpu", dtype=self.dtype, enabled=self.dtype is not None):
            out = {k: v.float() for k, v in self.model.fc_heads(self.encoder(x)).items()}
        present, green, inside = (out[k].argmax(1).numpy() for k in ("light_presence", "light_state", "intersection"))
        regression = out["regression"].numpy()
        return [{"light_present": float(present[i]), "light_state": (LightState.GREEN if green[i] else LightState.RED) if present[i] else -1,
                 "light_distance": float(regression[i, 0] if present[i] else 1.0) * LIGHT_RANGE_M, "in_intersection": float(inside[i]),
                 "lateral_distance": float(regression[i, 1]), "rotation": float(regression[i, 2]) * ROTATION_SCALE,
                 "obstacle_distance": np.inf} for i in range(len(stacks))]


def linear_probe(train_x: np.ndarray, train_y: np.ndarray, val_x: np.ndarray, val_y: np.ndarray, seed: int = 0, epochs: int = 300) -> float:
    """Balanced accuracy of a logistic regression (standardised features, Adam, L2) on val."""
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    xt, xv = torch.from_numpy((train_x - mean) / std).float(), torch.from_numpy((val_x - mean) / std).float()
    yt = torch.from_numpy(train_y.astype(np.int64))
    torch.manual_seed(seed)
    probe = torch.nn.Linear(xt.shape[1], 2)
    optimiser = torch.optim.Adam(probe.parameters(), lr=1e-3, weight_decay=1e-3)
    weights = torch.tensor([1.0 / max(1, int((yt == c).sum())) for c in (0, 1)]) * len(yt) / 2
    for _ in range(epochs):
        loss = torch.nn.functional.cross_entropy(probe(xt), yt, weight=weights)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    predicted = probe(xv).argmax(1).numpy()
    recalls = [np.mean(predicted[val_y == c] == c) for c in (0, 1) if np.any(val_y == c)]
    return float(np.mean(recalls))


def probes(encoder: FrozenEncoder, train: dict[str, np.ndarray], evaluations: dict[str, dict[str, np.ndarray]]) -> dict[str, float]:
    """Light-state probe (on frames with a light ahead) and obstacle-ahead probe, fit on
    ``train`` and scored on each split of ``evaluations`` (``{prefix: arrays}``): metrics
    ``<prefix>probe_light_state`` and ``<prefix>probe_obstacle_ahead``."""
    ft = encoder.features(train["images"], progress="probes: features of the training split")
    lt = train["light_present"] > 0.5
    results = {}
    for prefix, split in evaluations.items():
        fv, lv = encoder.features(split["images"], progress=f"probes: features of the {prefix.rstrip('_') or 'validation'} split"), split["light_present"] > 0.5
        if lt.any() and lv.any():
            results[f"{prefix}probe_light_state"] = linear_probe(ft[lt], train["light_green"][lt] > 0.5, fv[lv], split["light_green"][lv] > 0.5)
        results[f"{prefix}probe_obstacle_ahead"] = linear_probe(ft, train["obstacle_distance"] < OBSTACLE_AHEAD_M, fv,
                                                                split["obstacle_distance"] < OBSTACLE_AHEAD_M)
    return results
