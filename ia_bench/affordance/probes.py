"""``python -m ia_bench.affordance.probes DATASET ENCODER...``: what frozen features know.

Linear probes of the implicit affordances, before any RL: logistic regressions on an encoder's
standardised features, fit on the dataset's training split and scored as balanced accuracy on
its validation split (and on ``--test``, the unseen towns' data). The paper expects ``notl``
to lose the light state and ``noseg`` the obstacles:

* ``light_state``: red or green, on the frames with a light in view;
* ``obstacle_ahead``: a vehicle or pedestrian within 15 m on the route, on every frame;
* ``obstacle_ahead_no_light``: the same on the frames without a light in view. The autopilot
  queues at lights, and keeps more than 15 m behind a moving leader (IDM's gap at 40 km/h),
  so with a light in view features of the light alone predict obstacles. Such frames are
  rare: on the mini data, 64 of 5229 training frames and none of the validation or unseen
  towns' frames.

A split that holds one class of a probe's label gets no score for it: balanced accuracy is
then the recall of that class alone, not comparable across encoders.

The pretrain stage logs these as ``<split>probe_<name>``. This command re-measures cached
encoders on one dataset and gives each probe a 95% interval. A recorded episode's frames are
correlated, so the interval resamples whole episodes (a cluster bootstrap). The encoders after
the first also get the paired interval of their difference to it: the same resampled episodes
score both.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ia_bench.affordance.dataset import load
from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.train import CHECKPOINT, PRECISIONS

OBSTACLE_AHEAD_M = 15.0
BOOTSTRAP_SAMPLES = 1000


def _light_state(arrays):
    return arrays["light_present"] > 0.5, arrays["light_green"] > 0.5


def _obstacle_ahead(arrays):
    return np.ones(len(arrays["speed"]), dtype=bool), arrays["obstacle_distance"] < OBSTACLE_AHEAD_M


def _obstacle_ahead_no_light(arrays):
    return arrays["light_present"] < 0.5, arrays["obstacle_distance"] < OBSTACLE_AHEAD_M


# name -> arrays -> (the frames it is fit and scored on, the binary label of every frame)
PROBES = {"light_state": _light_state, "obstacle_ahead": _obstacle_ahead, "obstacle_ahead_no_light": _obstacle_ahead_no_light}


@dataclass
class Scored:
    """One probe's predictions on a split's frames, with their labels and episodes."""

    predicted: np.ndarray  # (F,) bool
    label: np.ndarray  # (F,) bool
    episode: np.ndarray  # (F,) int

    def balanced_accuracy(self, frames: np.ndarray | None = None) -> float:
        """The mean of the two classes' recalls (over ``frames``, indices with repeats, if
        given); NaN where a class is missing."""
        predicted, label = (self.predicted, self.label) if frames is None else (self.predicted[frames], self.label[frames])
        if label.all() or not label.any():
            return float("nan")
        return float(np.mean([np.mean(predicted[label == c] == c) for c in (False, True)]))


def linear_probe(train_x: np.ndarray, train_y: np.ndarray, seed: int = 0, epochs: int = 300) -> Callable[[np.ndarray], np.ndarray]:
    """A logistic regression (standardised features, class-balanced loss, Adam, L2) fit on
    (train_x, train_y): features (F, D) -> predicted labels (F,) bool."""
    mean, std = train_x.mean(0), train_x.std(0) + 1e-6
    xt = torch.from_numpy((train_x - mean) / std).float()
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

    @torch.no_grad()
    def predict(x: np.ndarray) -> np.ndarray:
        return probe(torch.from_numpy((x - mean) / std).float()).argmax(1).numpy() == 1

    return predict


def fit(train_features: np.ndarray, train: dict) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """Every probe that has frames to fit on (a tiny dataset's may hold one class only: such a
    probe predicts that class, and its balanced accuracy is that of chance)."""
    fitted = {}
    for name, select in PROBES.items():
        frames, label = select(train)
        if frames.any():
            fitted[name] = linear_probe(train_features[frames], label[frames])
    return fitted


def score(fitted: dict, features: np.ndarray, split: dict) -> dict[str, Scored]:
    """The fitted probes on a split, where it has frames of both classes for them."""
    scored = {}
    for name, predict in fitted.items():
        frames, label = PROBES[name](split)
        if label[frames].any() and not label[frames].all():
            scored[name] = Scored(predict(features[frames]), label[frames], split["episode"][frames])
    return scored


def probes(encoder: FrozenEncoder, train: dict[str, np.ndarray], evaluations: dict[str, dict[str, np.ndarray]]) -> dict[str, float]:
    """The probes fit on ``train`` and scored on each split of ``evaluations`` (``{prefix:
    arrays}``): metrics ``<prefix>probe_<name>``, balanced accuracies, for the probes with
    frames to fit on and to score."""
    fitted = fit(encoder.features(train["images"], progress="probes: features of the training split"), train)
    results = {}
    for prefix, split in evaluations.items():
        features = encoder.features(split["images"], progress=f"probes: features of the {prefix.rstrip('_') or 'validation'} split")
        results.update({f"{prefix}probe_{name}": s.balanced_accuracy() for name, s in score(fitted, features, split).items()})
    return results


def episode_resamples(episodes: np.ndarray, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0) -> list[np.ndarray]:
    """Frame indices of ``samples`` cluster-bootstrap draws: whole episodes, with replacement."""
    ids = np.unique(episodes)
    frames = {e: np.flatnonzero(episodes == e) for e in ids}
    rng = np.random.default_rng(seed)
    return [np.concatenate([frames[e] for e in rng.choice(ids, len(ids))]) for _ in range(samples)]


def interval(values: list[float]) -> tuple[float, float]:
    """The central 95% of the draws (those that hold both classes)."""
    return float(np.nanpercentile(values, 2.5)), float(np.nanpercentile(values, 97.5))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.affordance.probes", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path, help="the dataset the encoders were trained on (.ia_bench_cache/dataset/<key>)")
    parser.add_argument("encoders", type=Path, nargs="+", help="encoder folders (.ia_bench_cache/encoder/<key>); the first is the reference")
    parser.add_argument("--test", type=Path, help="a test dataset (the unseen towns': the run's test_dataset_key) to score on too")
    parser.add_argument("--precision", choices=sorted(PRECISIONS), default="fp32", help="the features' (the mini scale trains and probes in bf16)")
    parser.add_argument("--samples", type=int, default=BOOTSTRAP_SAMPLES, help="bootstrap draws")
    args = parser.parse_args(argv)
    for folder in args.encoders:
        if not (folder / CHECKPOINT).is_file():
            parser.error(f"{folder}: no {CHECKPOINT}; not an encoder folder")
    try:
        train = load(args.dataset)
        splits = {"validation": load(args.dataset, "validation")}
        if args.test is not None:
            splits["test"] = load(args.test, "all")
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    resamples = {name: episode_resamples(split["episode"], args.samples) for name, split in splits.items()}
    draws = {(split_name, name): _draws(split, select, resamples[split_name]) for split_name, split in splits.items()
             for name, select in PROBES.items()}  # the same draws score every encoder: paired
    print(f"balanced accuracy [95% interval over resampled episodes]; differences to {args.encoders[0].name}, paired")
    reference: dict[tuple[str, str], Scored] = {}
    for folder in args.encoders:
        encoder = FrozenEncoder(folder / CHECKPOINT, PRECISIONS[args.precision])
        fitted = fit(encoder.features(train["images"], progress=f"{folder.name}: training split"), train)
        for split_name, split in splits.items():
            scored = score(fitted, encoder.features(split["images"], progress=f"{folder.name}: {split_name}"), split)
            for name in [n for n in PROBES if n not in scored]:  # in PROBES' order, run after run
                print(f"{folder.name} {split_name:>10} {name:>24}: not scored (one class only, or no frames)", flush=True)
            for name, s in scored.items():
                drawn = draws[split_name, name]
                low, high = interval([s.balanced_accuracy(d) for d in drawn])
                line = f"{folder.name} {split_name:>10} {name:>24}: {s.balanced_accuracy():.3f} [{low:.3f}, {high:.3f}]"
                base = reference.setdefault((split_name, name), s)
                if base is not s:
                    low, high = interval([s.balanced_accuracy(d) - base.balanced_accuracy(d) for d in drawn])
                    line += f"  diff {s.balanced_accuracy() - base.balanced_accuracy():+.3f} [{low:+.3f}, {high:+.3f}]"
                print(line, flush=True)


def _draws(split: dict, select, resamples: list[np.ndarray]) -> list[np.ndarray]:
    """The resampled frames of the split, as indices into the probe's own frames."""
    on, _ = select(split)
    position = np.cumsum(on) - 1  # split frame -> its index among the probe's frames
    return [position[d[on[d]]] for d in resamples]


if __name__ == "__main__":
    main()
