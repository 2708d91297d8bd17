"""``python -m ia_bench.pipeline.perception AGENT [overrides]``: the heads where the agent drives.

The agent (its bag of snapshots) and the autopilot, its camera moved as the dataset's
(``dataset.lateral_augment_m``, ``dataset.yaw_augment_deg``), drive the evaluate stage's
protocol (its world, traffic, test weathers and seeds: the further arguments are the app's
overrides), and an encoder's lateral-distance and rotation heads read every frame
(``ia_bench.evaluation.perception``)::

    python -m ia_bench.pipeline.perception .ia_bench_cache/agent/<key> scale=mini town=town05 \\
        'evaluate.scenarios=[0,1,2,3]' evaluate.runs=1 evaluate.timeout_s=60
"""

from __future__ import annotations

from pathlib import Path

from hydra.errors import HydraException

from ia_bench.affordance.train import CHECKPOINT, encoder_folder
from ia_bench.config import ConfigError
from ia_bench.evaluation.perception import Augmentation, measure
from ia_bench.evaluation.policies import AgentPolicy
from ia_bench.pipeline.evaluate import URBAN
from ia_bench.pipeline.stages import agent_evaluation, agent_tool_parser
from ia_bench.precision import add_precision_argument


def main(argv: list[str] | None = None) -> None:
    parser = agent_tool_parser(
        "python -m ia_bench.pipeline.perception", __doc__, "scale=mini town=town05 evaluate.scenarios=[0,1]"
    )
    parser.add_argument(
        "--encoder", type=encoder_folder, help="the heads to measure (default: the agent's own encoder)"
    )
    add_precision_argument(parser, "the heads' (default: the agent's rl.encoder_precision)")
    parser.add_argument("--csv", type=Path, help="also write every frame's ground truth and reading here")
    parser.add_argument(
        "--by-command", action="store_true", help="a row per driver and navigation command (where the route turns)"
    )
    args = parser.parse_args(argv)
    try:
        cfg, plan = agent_evaluation(args.agent, args.overrides)
        protocol = plan.protocols[URBAN]
        augmentation = Augmentation(float(cfg.dataset.lateral_augment_m), float(cfg.dataset.yaw_augment_deg))
        agent = AgentPolicy(args.agent, cfg.evaluate.step, str(cfg.evaluate.bagging), bool(cfg.evaluate.noisy))
        table, frames = measure(
            protocol,
            agent,
            augmentation,
            args.encoder / CHECKPOINT if args.encoder else None,
            args.precision,
            args.by_command,
        )
    except (ConfigError, HydraException) as error:
        parser.error(str(error))
    print(
        f"the autopilot's camera moved up to {augmentation.lateral_m} m and {augmentation.yaw_deg} deg "
        "(dataset.lateral_augment_m, dataset.yaw_augment_deg)"
    )
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if args.csv is not None:
        frames.to_csv(args.csv, index=False)


if __name__ == "__main__":
    main()
