"""The heads where the agent drives (``ia_bench.evaluation.perception``,
``python -m ia_bench.pipeline.perception``): on hand-made frames, and end to end on a real agent
of the heads' control at the smoke scale."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
import torch
from hydra import compose, initialize_config_dir

from ia_bench.affordance.model import AffordanceModel, EncoderVariant
from ia_bench.affordance.train import CHECKPOINT, save_model
from ia_bench.config import conf_dir
from ia_bench.evaluation.perception import Augmentation, summarise
from ia_bench.pipeline.perception import main
from ia_bench.pipeline.stages import rl_config
from ia_bench.rl.learner import make_network
from ia_bench.rl.snapshots import save_config, save_snapshot
from ia_bench.sim.spec import WorldSpec
from ia_bench.vocab import Command

HEADS_LATERAL_M = 0.7  # what the test encoder's heads read in every frame


def frames(lateral_true, lateral_heads, rotation_true, rotation_heads) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "lateral_true_m": lateral_true,
            "lateral_heads_m": lateral_heads,
            "rotation_true_deg": rotation_true,
            "rotation_heads_deg": rotation_heads,
        }
    )


def test_the_errors_count_the_frames_in_the_rewards_range_and_say_how_many_lie_beyond_the_augmentation():
    world = WorldSpec()  # d_max 2 m, angle_max 30 deg
    table = summarise(
        frames([0.0, 0.5, -1.5, 3.0], [0.1, 0.5, -0.5, 0.0], [0.0, 5.0, -15.0, 0.0], [2.0, 5.0, -5.0, 0.0]),
        world,
        Augmentation(1.0, 10.0),
    )
    assert table["frames"] == 4 and table["in_range_pct"] == 75.0  # 3 m is past d_max: off the road, not counted
    assert table["lateral_mae_m"] == pytest.approx((0.1 + 0.0 + 1.0) / 3)
    assert table["rotation_mae_deg"] == pytest.approx((2.0 + 0.0 + 10.0) / 3)
    assert table["lateral_beyond_augment_pct"] == pytest.approx(100 / 3) and table[
        "rotation_beyond_augment_pct"
    ] == pytest.approx(100 / 3)
    assert table["lateral_corr"] == pytest.approx(np.corrcoef([0.1, 0.5, -0.5], [0.0, 0.5, -1.5])[0, 1])
    blind = summarise(frames([0.0, 0.5, -1.5], [0.2] * 3, [1.0, 2.0, 3.0], [0.0] * 3), world, Augmentation(1.0, 10.0))
    # a constant reading
    assert np.isnan(blind["lateral_corr"]) and blind["lateral_mae_m"] == pytest.approx((0.2 + 0.3 + 1.7) / 3)


@pytest.fixture(scope="module")
def agent(tmp_path_factory):
    """A heads' control agent whose encoder's heads ignore the image: 0.7 m left, no rotation."""
    root = tmp_path_factory.mktemp("perception")
    model = AffordanceModel(64, EncoderVariant.preset("all"))
    with torch.no_grad():
        last = model.regression[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.5, HEADS_LATERAL_M, 0.0]))
    (root / "encoder").mkdir()
    save_model(root / "encoder" / CHECKPOINT, model)
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        config = rl_config(
            compose("config", overrides=["encoder=predicted"]), root / "encoder" / CHECKPOINT, "predicted"
        )
    folder = root / "agent"
    folder.mkdir()
    save_config(folder, config)
    torch.manual_seed(0)
    save_snapshot(folder, config.agent.snapshot_every, make_network(config), config)
    return folder


def measured(agent, tmp_path, *overrides: str) -> pd.DataFrame:
    csv = tmp_path / f"frames{len(list(tmp_path.iterdir()))}.csv"
    main([str(agent), "evaluate.scenarios=[0]", "evaluate.timeout_s=3", *overrides, "--csv", str(csv)])
    return pd.read_csv(csv)


def test_the_agent_and_the_augmented_autopilot_are_read_by_the_heads_against_the_viewpoints_ground_truth(
    agent, tmp_path, capsys
):
    still = measured(agent, tmp_path, "dataset.lateral_augment_m=0", "dataset.yaw_augment_deg=0")
    table = capsys.readouterr().out
    assert "agent" in table and "autopilot" in table and "lateral_mae_m" in table
    assert set(still["driver"]) == {"agent", "autopilot"} and np.allclose(
        still["lateral_heads_m"], HEADS_LATERAL_M, atol=1e-2
    )
    autopilot = still[still["driver"] == "autopilot"]
    assert autopilot["lateral_true_m"].abs().max() < 0.5  # the expert keeps its lane, the camera on it
    moved = measured(agent, tmp_path, "dataset.lateral_augment_m=1.5", "dataset.yaw_augment_deg=15")
    shift = moved[moved["driver"] == "autopilot"]["lateral_true_m"].to_numpy() - autopilot["lateral_true_m"].to_numpy()
    # the episode's one viewpoint, the same drive
    assert abs(shift[0]) > 0.05 and shift == pytest.approx(shift[0], abs=1e-6)
    agent_frames = [
        f[f["driver"] == "agent"].drop(columns="lateral_heads_m").reset_index(drop=True) for f in (still, moved)
    ]
    pd.testing.assert_frame_equal(*agent_frames)  # the agent's camera is its own: never augmented
    capsys.readouterr()
    by_command = measured(agent, tmp_path, "dataset.lateral_augment_m=0", "dataset.yaw_augment_deg=0", "--by-command")
    # the table under its one-line header
    rows = pd.read_csv(io.StringIO(capsys.readouterr().out), sep=r"\s+", skiprows=1)
    assert set(rows["command"]) == {Command(c).name.lower() for c in by_command["command"]}
    assert rows.groupby("driver")["frames"].sum().to_dict() == by_command["driver"].value_counts().to_dict()


def test_a_folder_that_is_no_agent_and_an_oracle_without_heads_are_named(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([str(tmp_path)])
    assert "no config.json; not an agent folder" in capsys.readouterr().err
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        config = rl_config(compose("config", overrides=["encoder=explicit"]), None, "explicit")
    save_config(tmp_path, config)
    save_snapshot(tmp_path, config.agent.snapshot_every, make_network(config), config)
    with pytest.raises(SystemExit):
        main([str(tmp_path), "evaluate.timeout_s=3"])
    assert "torso reads no encoder; name one with --encoder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tmp_path), "evaluate.timeuot_s=3"])
    assert "evaluate.timeuot_s" in capsys.readouterr().err
