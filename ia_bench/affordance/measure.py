"""The heads of trained encoders on other data: ``python -m ia_bench.affordance.measure``.

The pretrain stage measures an encoder on its own validation split and on the unseen towns.
This command measures encoders on any collected dataset: one collected in weathers they never
saw, in another town, with other traffic. It asks the supervised phase the paper's "new
weather" question (the authors' NoCrash failures under test weathers came from their encoder
reading sun reflections on the road as obstacles, its supplementary). A dataset per weather::

    python -m ia_bench stages=[collect] scale=mini 'dataset.towns=[town05]' dataset.shards=4 \\
        'dataset.test_towns=[]' 'camera.weathers=[night]'
    python -m ia_bench.affordance.measure .ia_bench_cache/encoder/<key> --data .ia_bench_cache/dataset/<key> ...

One row per (encoder, dataset): the dataset's towns and weathers (from its manifest), its
frames and light frames, and the heads' metrics as the pretrain stage names them
(``ia_bench.affordance.train.evaluate``, without the split's prefix).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from ia_bench.affordance.dataset import MANIFEST, load
from ia_bench.affordance.train import CHECKPOINT, TrainSpec, encoder_folder, evaluate, load_model
from ia_bench.camera.spec import CameraSpec
from ia_bench.precision import add_precision_argument
from ia_bench.vocab import Manoeuvre

METRICS = (
    "miou_static",
    "iou_moving_obstacle",
    "light_presence_acc",
    "light_state_acc",
    "light_state_balanced_acc",
    "light_distance_mae_m",
    "intersection_acc",
    "lateral_mae_m",
    "lateral_mae_constant_m",
    "rotation_mae_deg",
    "lateral_mae_intersection_m",
    "lateral_mae_constant_intersection_m",
    "rotation_mae_intersection_deg",
    "rotation_mae_constant_intersection_deg",
    *(
        f"{name}_mae{guess}_intersection_{m.name.lower()}_{unit}"
        for m in Manoeuvre
        for name, unit in (("lateral", "m"), ("rotation", "deg"))
        for guess in ("", "_constant")
    ),
)


def describe(dataset: Path) -> dict[str, str]:
    """What a dataset was collected in: its towns and weathers, as its manifest records them."""
    config = json.loads((dataset / MANIFEST).read_text())["config"]
    weathers = config["camera"].get("weathers", CameraSpec.weathers)  # a camera that names none: the default
    towns = [
        town if isinstance(town, str) else town["name"] for town in config["towns"]
    ]  # a preset's name, or a town's spec
    return {"towns": ",".join(towns), "weathers": weathers if isinstance(weathers, str) else ",".join(weathers)}


def measure(encoders: list[Path], datasets: list[Path], split: str = "all", precision: str = "fp32") -> pd.DataFrame:
    """The table: one row per (encoder, dataset), each dataset loaded once for all encoders."""
    models = [(folder, load_model(folder / CHECKPOINT)[0]) for folder in encoders]
    spec = TrainSpec(precision=precision)
    rows = []
    with tqdm(total=len(encoders) * len(datasets), desc="measure", unit="pair") as bar:
        for dataset in datasets:
            arrays = load(dataset, split)
            about = {
                "dataset": dataset.name,
                **describe(dataset),
                "frames": len(arrays["speed"]),
                "light_frames": int(arrays["light_present"].sum()),
            }
            for folder, model in models:
                metrics = evaluate(model, arrays, "", spec)  # no prefix: the bare names
                rows.append(
                    {"encoder": folder.name, **about, **{name: metrics.get(name, float("nan")) for name in METRICS}}
                )
                bar.update()
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m ia_bench.affordance.measure",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "encoders", type=encoder_folder, nargs="+", help="encoder folders (.ia_bench_cache/encoder/<key>)"
    )
    parser.add_argument(
        "--data", type=Path, nargs="+", required=True, help="dataset folders (.ia_bench_cache/dataset/<key>)"
    )
    parser.add_argument(
        "--split", choices=("all", "train", "validation"), default="all", help="which of each dataset's episodes"
    )
    add_precision_argument(parser, "the heads' (as pretrain.precision)", "fp32")
    parser.add_argument("--csv", type=Path, help="also write the table here")
    args = parser.parse_args(argv)
    for folder in args.data:
        if not (folder / MANIFEST).is_file():
            parser.error(f"{folder}: no {MANIFEST}; not a dataset folder")
    try:
        table = measure(args.encoders, args.data, args.split, args.precision)
    except (FileNotFoundError, ValueError) as error:
        parser.error(str(error))
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if args.csv is not None:
        table.to_csv(args.csv, index=False)


if __name__ == "__main__":
    main()
