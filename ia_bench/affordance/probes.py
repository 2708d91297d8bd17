"""``python -m ia_bench.affordance.probes DATASET ENCODER...``: what frozen features know.

Linear probes of the implicit affordances, before any RL: logistic regressions on an encoder's
standardised features, fit on the dataset's training split and scored as balanced accuracy on
its validation split (and on ``--test``, the unseen towns' data). The paper expects ``notl``
to lose the light state and ``noseg`` the obstacles:

* ``light_state``: red or green, on the frames with a light in view;
* ``obstacle_ahead``: a vehicle or pedestrian within 15 m on the route, on every frame;
* ``obstacle_ahead_no_light``: the same on the frames without a light in view;
* ``obstacle_in_view``: vehicles or pedestrians cover at least 1.25% of the road ahead in the
  current frame's labels (its lower half's middle columns), in any lane or direction: what
  the segmentation loss teaches, and what the autopilot's driving does not reveal, since it
  answers only to what is on its route.

A split that holds one class of a probe's label gets no score for it: balanced accuracy is
then the recall of that class alone, not comparable across encoders.

What a probe can know without seeing the obstacle: the autopilot drives by the light and by
what is ahead, so the light's state and distance and the ego's speed, which any variant's
features may hold (``noseg``'s light heads, the frame stack's motion), predict obstacles too.
In the training world it queues only at lights and keeps more than 15 m behind a moving
leader (IDM's gap at 40 km/h): on the mini data, 82 of 17166 training frames without a light
in view hold an obstacle, and none of the validation or unseen towns' frames. The command
therefore also scores the ``situation`` baseline, a table of each probe's label by the
frame's speed, light distance, light state (not for ``light_state``) and in-intersection, on
the ground truth. Data with obstacles away from lights can be collected in the evaluation
world, with pedestrians crossing ahead often (``dataset.world_mode=eval
dataset.traffic=crossings``, see docs/experiments/2026-12-14-supervised-phase.md).

The pretrain stage logs the probes as ``<split>probe_<name>`` and keeps their every prediction
beside the checkpoint (``outputs/probes.npz``). This command gives each probe a 95% interval,
from those predictions where they are of the same datasets and precision, else by probing
the encoder again (its features on every frame of the splits: ~10 min an encoder at the
mini scale). A recorded episode's frames are correlated, so the interval resamples whole
episodes (a cluster bootstrap). Each encoder also gets the paired interval of its
difference to the situation baseline, and each after the first of its difference to the
first: the same resampled episodes score both. With ``--decoder``, an encoder with a
segmentation decoder also gets ``obstacle_in_view`` as its decoder sees it (the label
computed on the decoder's mask of the current frame, nothing fit), paired with its linear
probe: a decoder that sees the obstacles the probe misses means features that hold them
non-linearly; one that does not either, a loss that has not taught them.

The intervals are over episodes, not over trainings: two trainings of one variant differ
too. Encoders of the same variant (the checkpoint's, as trained with another
``pretrain.seed``) are therefore also pooled: the variant's score is the mean of its
trainings' on the same resampled episodes, paired with the first encoder's variant the same
way, and its line gives the range of its trainings' scores.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ia_bench import sealed
from ia_bench.affordance.dataset import load_splits
from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.train import CHECKPOINT, OUTPUTS, encoder_folder, read_signature
from ia_bench.precision import PRECISIONS, add_precision_argument, resolve_precision
from ia_bench.vocab import SemanticClass

OBSTACLE_AHEAD_M = 15.0
BOOTSTRAP_SAMPLES = 1000
SPEED_BINS_MPS = (0.5, 2.0, 5.0, 8.0)  # standing, creeping, slow, moving, cruising (40 km/h: 11 m/s)
LIGHT_BINS_M = (10.0, 20.0, 30.0)  # the stop line's distance, within the light's 45 m range
OBSTACLE_IN_VIEW_FRACTION = 0.0125  # of the view's lower half's middle columns (29 px at 96x96)
SCORES = "probes.npz"  # in an encoder entry's outputs/: every probe's predictions, see save_scores
METRIC_PREFIX = {"validation": "", "test": "test_"}  # a split's, in the pretrain stage's metric names


def _light_state(arrays):
    return arrays["light_present"] > 0.5, arrays["light_green"] > 0.5


def _obstacle_ahead(arrays):
    return np.ones(len(arrays["speed"]), dtype=bool), arrays["obstacle_distance"] < OBSTACLE_AHEAD_M


def _obstacle_ahead_no_light(arrays):
    return arrays["light_present"] < 0.5, arrays["obstacle_distance"] < OBSTACLE_AHEAD_M


def obstacle_in_view(labels: np.ndarray) -> np.ndarray:
    """Label images (F, H, W) -> (F,) bool: moving obstacles cover at least
    OBSTACLE_IN_VIEW_FRACTION of the road ahead (the lower half's middle columns)."""
    height, width = labels.shape[1:]
    road_ahead = labels[:, height // 2 :, width // 4 : 3 * width // 4] == SemanticClass.MOVING_OBSTACLE
    return road_ahead.mean(axis=(1, 2)) >= OBSTACLE_IN_VIEW_FRACTION


def _obstacle_in_view(arrays):
    return np.ones(len(arrays["labels"]), dtype=bool), obstacle_in_view(arrays["labels"][:, -1])  # the current frame's


# name -> arrays -> (the frames it is fit and scored on, the binary label of every frame)
PROBES = {
    "light_state": _light_state,
    "obstacle_ahead": _obstacle_ahead,
    "obstacle_ahead_no_light": _obstacle_ahead_no_light,
    "obstacle_in_view": _obstacle_in_view,
}


@dataclass
class Scored:
    """One probe's predictions on a split's frames, with their labels and episodes."""

    predicted: np.ndarray  # (F,) bool
    label: np.ndarray  # (F,) bool
    episode: np.ndarray  # (F,) int

    def balanced_accuracy(self, frames: np.ndarray | None = None) -> float:
        """The mean of the two classes' recalls (over ``frames``, indices with repeats, if
        given); NaN where a class is missing."""
        predicted, label = (
            (self.predicted, self.label) if frames is None else (self.predicted[frames], self.label[frames])
        )
        if label.all() or not label.any():
            return float("nan")
        return float(np.mean([np.mean(predicted[label == c] == c) for c in (False, True)]))


@dataclass
class Pooled:
    """One probe of several trainings of a variant, on the same frames: scored as the mean of
    their balanced accuracies, so that a paired draw scores the variant, not one training."""

    trainings: list[Scored]

    def balanced_accuracy(self, frames: np.ndarray | None = None) -> float:
        return float(np.mean([s.balanced_accuracy(frames) for s in self.trainings]))

    def spread(self) -> str:
        """The range of the trainings' scores on the whole split."""
        scores = [s.balanced_accuracy() for s in self.trainings]
        return f"{min(scores):.3f}..{max(scores):.3f}"


def pool(trainings: list[dict[str, dict[str, Scored]]]) -> dict[str, dict[str, Pooled]]:
    """{split: {probe: Pooled}} of several trainings' {split: {probe: Scored}}, for the probes
    each of them was scored on."""
    return {
        split: {
            name: Pooled([t[split][name] for t in trainings])
            for name in scored
            if all(name in t[split] for t in trainings)
        }
        for split, scored in trainings[0].items()
    }


def linear_probe(
    train_x: np.ndarray, train_y: np.ndarray, seed: int = 0, epochs: int = 300
) -> Callable[[np.ndarray], np.ndarray]:
    """A logistic regression (standardised features, class-balanced loss, Adam, L2) fit on
    (train_x, train_y): features (F, D) -> predicted labels (F,) bool."""
    mean, std = train_x.mean(0), train_x.std(0)
    std = np.where(std > 1e-6, std, 1.0)  # a feature constant in training (a dead unit) is not blown up where it fires
    standardised = train_x - mean
    standardised /= std  # in place: one copy of the features, not two
    xt = torch.from_numpy(standardised).float()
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


def situation(arrays: dict, light_state: bool = True) -> np.ndarray:
    """(F, 1) each frame's cell of speed (5 bins) x light (none, or 4 distance bins, x its
    state with ``light_state``) x in-intersection, from the ground truth."""
    speed = np.digitize(arrays["speed"], SPEED_BINS_MPS)
    states = 2 if light_state else 1
    light = (
        1 + np.digitize(arrays["light_distance"], LIGHT_BINS_M) * states + (arrays["light_green"] > 0.5) * (states - 1)
    )
    light = np.where(arrays["light_present"] > 0.5, light, 0)
    cells_per_speed = 1 + (len(LIGHT_BINS_M) + 1) * states
    return (((speed * cells_per_speed + light) * 2 + (arrays["in_intersection"] > 0.5)).astype(np.int64))[:, None]


def situation_table(train_cells: np.ndarray, train_y: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """The class-balanced lookup table of the label by cell (train_cells (F, 1), from
    :func:`situation`): a cell predicts the class it holds more of, each class's count over
    its total; an unseen cell, none."""
    cells = train_cells[:, 0]
    size = int(cells.max()) + 1

    def share(of: np.ndarray) -> np.ndarray:
        return np.bincount(cells[of], minlength=size) / max(1, int(of.sum()))

    positive = share(train_y) > share(~train_y)
    return lambda x: np.where(x[:, 0] < size, positive[np.minimum(x[:, 0], size - 1)], False)


Inputs = Callable[[str], np.ndarray]  # a probe's name -> what it reads of a split, (F, D) one row per frame
Learner = Callable[[np.ndarray, np.ndarray], Callable[[np.ndarray], np.ndarray]]  # (x, y) -> predict


def situations_of(arrays: dict) -> Inputs:
    """The situation cells each probe's baseline reads: not the light's state for ``light_state``."""
    return lambda name: situation(arrays, light_state=name != "light_state")


def fit(inputs: Inputs, train: dict, learner: Learner = linear_probe) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """Every probe that has frames to fit on (a tiny dataset's may hold one class only: such a
    probe predicts that class, and its balanced accuracy is that of chance), ``learner`` fit on
    its ``inputs`` of the training split: linear probes of features, or situation tables."""
    fitted = {}
    for name, select in PROBES.items():
        frames, label = select(train)
        if frames.any():
            x = inputs(name)
            # every frame: no copy of the features
            fitted[name] = learner(x if frames.all() else x[frames], label[frames])
    return fitted


def scorable(split: dict, names=PROBES) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{probe: (its frames, their labels)} for the probes of ``names`` that the split has
    frames of both classes for."""
    selected = {name: PROBES[name](split) for name in names}
    return {
        name: (frames, label[frames])
        for name, (frames, label) in selected.items()
        if label[frames].any() and not label[frames].all()
    }


def score(fitted: dict, inputs: Inputs, split: dict) -> dict[str, Scored]:
    """The fitted probes on their ``inputs`` of a split, where it has frames of both classes for them."""
    return {
        name: Scored(fitted[name](inputs(name)[frames]), label, split["episode"][frames])
        for name, (frames, label) in scorable(split, fitted).items()
    }


def as_metrics(scores: dict[str, dict[str, Scored]]) -> dict[str, float]:
    """The pretrain stage's metrics ``<prefix>probe_<name>`` of {split: {probe: Scored}}
    (split "validation" or "test"): balanced accuracies."""
    return {
        f"{METRIC_PREFIX[split]}probe_{name}": s.balanced_accuracy()
        for split, scored in scores.items()
        for name, s in scored.items()
    }


def save_scores(path: Path, scores: dict[str, dict[str, Scored]], keys: dict[str, str | None], precision: str) -> None:
    """Write {split: {probe: Scored}} to ``path`` (.npz) with what they were measured on:
    ``keys`` {split: its dataset's cache key}, and the features' precision."""
    arrays = {
        f"{split}/{name}/{field}": getattr(s, field)
        for split, scored in scores.items()
        for name, s in scored.items()
        for field in ("predicted", "label", "episode")
    }

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:  # a handle: np.savez would add ".npz" to the temporary name
            np.savez_compressed(
                handle, **arrays, measured_on=np.array(json.dumps({"keys": keys, "precision": precision}))
            )

    sealed.write(path, write)


def read_scores(path: Path, keys: dict[str, str | None], precision: str) -> dict[str, dict[str, Scored]] | None:
    """The {split: {probe: Scored}} saved at ``path`` for the splits of ``keys`` ({split: its
    dataset's cache key}), or None: no file, or one measured on other data or in another
    precision."""
    if not path.is_file():
        return None
    with np.load(sealed.verify(path)) as saved:
        measured = json.loads(str(saved["measured_on"]))
        if measured["precision"] != precision or any(measured["keys"].get(split) != key for split, key in keys.items()):
            return None
        fields = {tuple(name.split("/")): saved[name] for name in saved.files if name != "measured_on"}
    return {
        split: {
            name: Scored(*(fields[split, name, f] for f in ("predicted", "label", "episode")))
            for name in PROBES
            if (split, name, "label") in fields
        }
        for split in keys
    }


def linear_scores(
    encoder: FrozenEncoder, train: dict, splits: dict[str, dict], label: str
) -> dict[str, dict[str, Scored]]:
    """{split: {probe: Scored}}: linear probes of the encoder's features, fit on ``train`` and
    scored on each split (``label`` names the progress bars)."""
    train_features = encoder.features(train["images"], progress=f"{label}: training split")
    fitted = fit(lambda _: train_features, train)
    scores = {}
    for name, split in splits.items():
        features = encoder.features(split["images"], progress=f"{label}: {name.rstrip('_') or 'validation'} split")
        scores[name] = score(fitted, lambda _, features=features: features, split)
    return scores


def decoder_scores(encoder: FrozenEncoder, splits: dict[str, dict], label: str) -> dict[str, dict[str, Scored]]:
    """{split: {"obstacle_in_view": Scored}}: the probe's label read from the encoder's own
    segmentation of the current frame, nothing fit. Where the decoder sees the obstacles
    that a linear probe of the features misses, the features hold them but not linearly;
    where it does not either, the segmentation loss has not taught them."""
    scores = {}
    for name, split in splits.items():
        scores[name] = {}
        for probe, (frames, truth) in scorable(split, ("obstacle_in_view",)).items():
            seen = encoder.current_labels(
                split["images"], progress=f"{label}: {name.rstrip('_') or 'validation'} split, decoder"
            )
            scores[name][probe] = Scored(obstacle_in_view(seen)[frames], truth, split["episode"][frames])
    return scores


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
    parser = argparse.ArgumentParser(
        prog="python -m ia_bench.affordance.probes",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "dataset",
        type=Path,
        help="a dataset (.ia_bench_cache/dataset/<key>): the probes fit on its training "
        "split and are scored on its validation split (the encoders' own, or the obstacle probe's data)",
    )
    parser.add_argument(
        "encoders",
        type=encoder_folder,
        nargs="+",
        help="encoder folders (.ia_bench_cache/encoder/<key>); the first is the reference",
    )
    parser.add_argument(
        "--test", type=Path, help="a test dataset (the unseen towns': the run's test_dataset_key) to score on too"
    )
    add_precision_argument(
        parser, "the features' (the mini scale trains and probes in auto's: bf16 where the CPU computes in it)", "fp32"
    )
    parser.add_argument("--samples", type=int, default=BOOTSTRAP_SAMPLES, help="bootstrap draws")
    parser.add_argument(
        "--decoder",
        action="store_true",
        help="also score obstacle_in_view as each encoder's segmentation decoder "
        "sees it, against its linear probe (encoders with a decoder; ~1.5 min a split at the mini scale)",
    )
    args = parser.parse_args(argv)
    args.precision = resolve_precision(args.precision)
    try:  # the frame stacks (most of a split) streamed from disk, read only for the encoders probed again
        splits = load_splits(args.dataset, ("train", "validation"), stream_images=True)
        if args.test is not None:
            splits["test"] = load_splits(args.test, ("all",), stream_images=True)["all"]
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    train = splits.pop("train")
    keys = {"validation": args.dataset.name, **({"test": args.test.name} if args.test is not None else {})}
    saved = {folder: read_scores(folder / OUTPUTS / SCORES, keys, args.precision) for folder in args.encoders}
    saved = {folder: s if s is not None and _labelled_as(s, splits) else None for folder, s in saved.items()}
    resamples = {name: episode_resamples(split["episode"], args.samples) for name, split in splits.items()}
    draws = {
        (split_name, name): _draws(split, select, resamples[split_name])
        for split_name, split in splits.items()
        for name, select in PROBES.items()
    }  # the same draws score every encoder: paired
    print(
        f"balanced accuracy [95% interval over resampled episodes]; the encoders' paired differences to the situation "
        f"baseline (speed, light, in-intersection: the ground truth, no pixels) and to {args.encoders[0].name}"
    )
    baseline = _situation_scores(train, splits)
    _print("situation", baseline, draws, {})
    measured = {}  # folder -> its linear probes' {split: {probe: Scored}}
    for folder in args.encoders:
        scores = saved[folder]
        print(
            f"{folder.name}: {'probed again' if scores is None else 'the pretrain stage predictions'}", file=sys.stderr
        )
        # none saved, or of other data, precision or probe definitions: probed again; loaded once for both
        encoder = (
            FrozenEncoder(folder / CHECKPOINT, PRECISIONS[args.precision]) if scores is None or args.decoder else None
        )
        if scores is None:
            scores = linear_scores(encoder, train, splits, folder.name)
        first = measured.get(args.encoders[0])
        _print(folder.name, scores, draws, {"situation": baseline, **({args.encoders[0].name: first} if first else {})})
        measured[folder] = scores
        if args.decoder and encoder.model.variant.segmentation:
            _print(
                f"{folder.name} decoder",
                decoder_scores(encoder, splits, folder.name),
                draws,
                {"situation": baseline, folder.name: scores},
                ("obstacle_in_view",),
            )
    _print_variants(measured, draws, reference=args.encoders[0])


def _print_variants(measured: dict[Path, dict], draws: dict, reference: Path) -> None:
    """Where several encoders are trainings of one variant: each variant's pooled probes,
    paired with the reference encoder's variant."""
    names = {folder: read_signature(folder / CHECKPOINT)["name"] for folder in measured}
    trainings: dict[str, list[Path]] = {}
    for folder, name in names.items():
        trainings.setdefault(name, []).append(folder)
    if all(len(folders) == 1 for folders in trainings.values()):
        return
    print(
        "by variant: the mean of its trainings' scores, paired on the same resampled episodes; "
        "then the range of its trainings' scores "
        f"({'; '.join(f'{name}: ' + ', '.join(f.name for f in folders) for name, folders in trainings.items())})"
    )
    pooled = {name: pool([measured[f] for f in folders]) for name, folders in trainings.items()}
    first = names[reference]
    for name, scores in pooled.items():
        _print(
            f"{name} x{len(trainings[name])}",
            scores,
            draws,
            {} if name == first else {f"{first} x{len(trainings[first])}": pooled[first]},
        )


def _labelled_as(scores: dict[str, dict[str, Scored]], splits: dict[str, dict]) -> bool:
    """Whether saved scores hold the probes this version scores on the splits, with its labels."""
    for split_name, split in splits.items():
        expected, held = scorable(split), scores.get(split_name, {})
        if held.keys() != expected.keys() or any(
            not np.array_equal(held[n].label, label) for n, (_, label) in expected.items()
        ):
            return False
    return True


def _situation_scores(train: dict, splits: dict) -> dict[str, dict[str, Scored]]:
    """{split: {probe: Scored}}: the situation tables, fit on ``train``."""
    fitted = fit(situations_of(train), train, situation_table)
    return {name: score(fitted, situations_of(split), split) for name, split in splits.items()}


def _print(
    source: str, scores: dict[str, dict[str, Scored | Pooled]], draws: dict, references: dict[str, dict], names=PROBES
) -> None:
    """One line per split and probe of ``names``: the score, its interval, the paired
    difference to each reference's score on the same resampled episodes, and a pooled
    score's range over its trainings."""
    for split_name, scored in scores.items():
        for name in [n for n in names if n not in scored]:  # in PROBES' order, run after run
            print(f"{source:>16} {split_name:>10} {name:>24}: not scored (one class only, or no frames)", flush=True)
        for name, s in scored.items():
            drawn = draws[split_name, name]
            low, high = interval([s.balanced_accuracy(d) for d in drawn])
            line = f"{source:>16} {split_name:>10} {name:>24}: {s.balanced_accuracy():.3f} [{low:.3f}, {high:.3f}]"
            for reference_name, reference in references.items():
                base = reference[split_name].get(name)
                if base is not None:
                    low, high = interval([s.balanced_accuracy(d) - base.balanced_accuracy(d) for d in drawn])
                    line += (
                        f"  vs {reference_name} {s.balanced_accuracy() - base.balanced_accuracy():+.3f} "
                        f"[{low:+.3f}, {high:+.3f}]"
                    )
            if isinstance(s, Pooled) and len(s.trainings) > 1:
                line += f"  trainings {s.spread()}"
            print(line, flush=True)


def _draws(split: dict, select, resamples: list[np.ndarray]) -> list[np.ndarray]:
    """The resampled frames of the split, as indices into the probe's own frames."""
    on, _ = select(split)
    position = np.cumsum(on) - 1  # split frame -> its index among the probe's frames
    return [position[d[on[d]]] for d in resamples]


if __name__ == "__main__":
    main()
