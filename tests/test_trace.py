"""An agent's episodes step by step (``ia_bench.evaluation.trace``, ``python -m
ia_bench.pipeline.trace``): the standstills of hand-made frames, and a real oracle's episode."""

from __future__ import annotations

import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir

from ia_bench.config import conf_dir
from ia_bench.evaluation.trace import standstills
from ia_bench.pipeline.stages import rl_config
from ia_bench.pipeline.trace import main
from ia_bench.rl.learner import make_network
from ia_bench.rl.snapshots import save_config, save_snapshot


def frames(speeds: list[float], lights: list[str], desired: list[float]) -> pd.DataFrame:
    n = len(speeds)
    return pd.DataFrame(
        {
            "t_s": [0.1 * k for k in range(n)],
            "speed_mps": speeds,
            "desired_mps": desired,
            "command": ["straight"] * n,
            "light": lights,
            "light_distance_m": [2.0] * n,
            "obstacle_distance_m": [50.0] * n,
            "lateral_m": [-1.0] * n,
            "rotation_deg": [4.0] * n,
        }
    )


def test_a_standstill_says_how_long_and_how_much_of_it_the_reward_asked_for_motion():
    # 1 s moving, 13 s standing (6 at a red, then 7 at a green), 1 s moving, 5 s standing
    speeds = [5.0] * 10 + [0.0] * 130 + [5.0] * 10 + [0.0] * 50
    lights = ["none"] * 10 + ["red"] * 60 + ["green"] * 70 + ["green"] * 10 + ["none"] * 50
    desired = [11.0] * 10 + [0.0] * 60 + [11.0] * 70 + [11.0] * 10 + [11.0] * 50
    table = standstills(frames(speeds, lights, desired), min_s=10.0)
    assert len(table) == 1  # the 5 s one is shorter than asked
    (row,) = table.to_dict("records")
    assert (row["from_s"], row["to_s"]) == pytest.approx((1.0, 13.9))
    assert row["green_pct"] == pytest.approx(100 * 70 / 130) and row["free_pct"] == pytest.approx(100 * 70 / 130)
    assert row["command"] == "straight" and row["lateral_m"] == -1.0
    assert len(standstills(frames(speeds, lights, desired), min_s=4.0)) == 2


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    """An oracle agent of random weights: it reads the ground truth, so no encoder to train."""
    folder = tmp_path_factory.mktemp("trace")
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        config = rl_config(compose("config", overrides=["encoder=explicit"]), None, "explicit")
    save_config(folder, config)
    torch.manual_seed(0)
    save_snapshot(folder, config.agent.snapshot_every, make_network(config), config)
    return folder


def test_an_episode_is_traced_one_row_per_decision_as_the_protocol_drives_it(oracle, tmp_path, capsys):
    csv = tmp_path / "trace.csv"
    main([str(oracle), "evaluate.timeout_s=3", "--episodes", "0:0", "--csv", str(csv)])
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    assert header.startswith("scenario 0 run 0 (seed ") and "intersections crossed" in header
    assert "its last 3 s:" in out
    trace = pd.read_csv(csv)
    steps = int(header.split(" after ")[1].split(" steps")[0])
    assert len(trace) == steps and trace["t_s"].is_monotonic_increasing  # one row per decision
    assert set(trace["scenario"]) == {0} and trace["command"].isin(["follow_lane", "left", "right", "straight"]).all()


def test_an_episode_outside_the_protocol_or_a_bad_one_is_named(oracle, capsys):
    with pytest.raises(SystemExit):
        main([str(oracle), "evaluate.timeout_s=3", "--episodes", "0:7"])  # the smoke protocol: 1 run
    assert "scenario 0 run 7: not an episode of this protocol" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(oracle), "--episodes", "zero"])
    assert "'zero': scenario:run, e.g. 1:0" in capsys.readouterr().err
