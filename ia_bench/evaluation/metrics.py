"""The paper's metrics, from the per-episode records (``EpisodeRecord`` rows of a table).

* ``inters_pct`` (Inters.): the % of its intersections an episode crossed, averaged over episodes;
* ``tl_pct`` (TL): the % of traffic lights passed without running the red;
* ``ped_pct`` (Ped.): the % of pedestrians met and passed without a collision, over those the
  episode resolved (passed, or hit);
* ``osc_deg`` (Osc.): the mean absolute rotation between the agent and the road, in degrees,
  averaged over episodes;

plus the distance driven, the infractions by kind, and the termination causes.
"""

from __future__ import annotations

import pandas as pd

INFRACTIONS = ("red_lights", "collisions_vehicle", "collisions_pedestrian", "collisions_static")


def _percent(numerator: float, denominator: float) -> float:
    return 100.0 * numerator / denominator if denominator > 0 else float("nan")


def aggregate(records: pd.DataFrame) -> dict[str, float]:
    """The metrics of a table of episode records (NaN where nothing was met: no light passed, ...)."""
    if records.empty:
        raise ValueError("no episodes to aggregate")
    def total(column: str) -> float:
        return float(records[column].sum())

    urban = records[records["intersections_total"] > 0]
    metrics = {
        "inters_pct": float((100.0 * urban["intersections_crossed"] / urban["intersections_total"]).mean()) if len(urban) else float("nan"),
        "tl_pct": _percent(total("lights_passed") - total("red_lights"), total("lights_passed")),
        "ped_pct": _percent(total("pedestrians_passed"), total("pedestrians_passed") + total("collisions_pedestrian")),
        "osc_deg": float(records["mean_abs_rotation_deg"].mean()),
        "distance_m": float(records["distance_m"].mean()),
        "episodes": float(len(records)),
        "infractions": sum(total(k) for k in INFRACTIONS),
        **{k: total(k) for k in INFRACTIONS},
    }
    for reason, count in records["reason"].value_counts().items():
        metrics[f"termination_{reason}"] = float(count)
    return metrics
