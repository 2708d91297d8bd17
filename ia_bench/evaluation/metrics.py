"""The paper's metrics, from the per-episode records (``EpisodeRecord`` rows of a table).

* ``inters_pct`` (Inters.): the % of its intersections an episode crossed, averaged over episodes;
* ``tl_pct`` (TL): the % of traffic lights passed without running the red;
* ``ped_pct`` (Ped.): the % of pedestrians met and passed without a collision, over those the
  episode resolved (passed, or hit);
* ``osc_deg`` (Osc.): the mean absolute rotation between the agent and the road, in degrees,
  averaged over episodes;

plus the distance driven, the infractions by kind, and the termination causes. Given the suite
the episodes drove, Inters. is also split by manoeuvre (``inters_<left|right|straight>_pct``):
where a policy fails is often one kind of turn, which the mean hides (an agent that takes
every left turn and no right one scores by how far into its routes the first right turn lies).
"""

from __future__ import annotations

import pandas as pd

from ia_bench.evaluation.suites import Suite
from ia_bench.vocab import Manoeuvre

INFRACTIONS = ("red_lights", "collisions_vehicle", "collisions_pedestrian", "collisions_static")
MANOEUVRES = tuple(m.name.lower() for m in Manoeuvre)  # the <kind> of inters_<kind>_pct and inters_<kind>_attempted
FAILURES = ("collision_static", "lost_route")  # what ends an evaluation episode short of its route, bar the time limit


def _percent(numerator: float, denominator: float) -> float:
    return 100.0 * numerator / denominator if denominator > 0 else float("nan")


def aggregate(records: pd.DataFrame, suite: Suite | None = None) -> dict[str, float]:
    """The metrics of a table of episode records (NaN where nothing was met: no light passed, ...);
    with the ``suite`` the records' scenarios index, Inters. by manoeuvre too."""
    if records.empty:
        raise ValueError("no episodes to aggregate")

    def total(column: str) -> float:
        return float(records[column].sum())

    urban = records[records["intersections_total"] > 0]
    metrics = {
        "inters_pct": float((100.0 * urban["intersections_crossed"] / urban["intersections_total"]).mean())
        if len(urban)
        else float("nan"),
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
    if suite is not None and len(urban):
        metrics.update(by_manoeuvre(urban, suite))
    return metrics


def by_manoeuvre(records: pd.DataFrame, suite: Suite) -> dict[str, float]:
    """Per manoeuvre, the intersections attempted (those crossed, and the one an episode was
    heading for when it failed: off the route or into a static object, not at the time limit)
    and the % of them crossed: ``inters_<kind>_attempted`` and ``inters_<kind>_pct`` (NaN where
    none was). Pooled over episodes, as each route meets each kind a different number of times."""
    attempted = dict.fromkeys(Manoeuvre, 0)
    crossed = dict.fromkeys(Manoeuvre, 0)
    for scenario, count, reason in zip(records["scenario"], records["intersections_crossed"], records["reason"]):
        orders = suite.scenarios[int(scenario)].orders
        for manoeuvre in orders[:count]:
            crossed[manoeuvre] += 1
            attempted[manoeuvre] += 1
        if reason in FAILURES and count < len(orders):
            attempted[orders[count]] += 1
    metrics = {}
    for manoeuvre, name in zip(Manoeuvre, MANOEUVRES):
        metrics[f"inters_{name}_attempted"] = float(attempted[manoeuvre])
        metrics[f"inters_{name}_pct"] = _percent(crossed[manoeuvre], attempted[manoeuvre])
    return metrics
