"""The stage graph's configs, composed by Hydra's compose API: each field's check, multi-town
training (Table 3), the oracles' envs."""

from __future__ import annotations

import re
from dataclasses import replace

import mlflow
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_app import app

from ia_bench.affordance.model import EncoderVariant
from ia_bench.config import ConfigError, conf_dir
from ia_bench.evaluation.policies import AgentPolicy, PolicySpec
from ia_bench.pipeline import cache
from ia_bench.pipeline.evaluate import URBAN, curve_steps, evaluation_key, plan_evaluation, reads_pixels
from ia_bench.pipeline.stages import agent_key, plan, rl_config
from ia_bench.rl.backends import build_actor
from ia_bench.rl.learner import make_network
from ia_bench.rl.snapshots import save_config, save_snapshot


def composed(*overrides: str):
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("config", overrides=list(overrides))


@pytest.mark.parametrize(
    "override, message",
    [
        ("traffic.vehicles=-3", "traffic.vehicles: must be >= 0"),
        ("stages=[drive] drive.scenarios=[12]", "drive.scenarios"),
        ("+town.colour=red", "unknown field"),
        ("world.mode=race", "world.mode"),
        ("stages=[fly]", "unknown stage"),
        ("camera.resolution=100", "camera.resolution"),
        ("stages=[train] rl.learn_start=1", "rl.learn_start"),
        ("stages=[train] apex.actors=0", "apex.actors: must be > 0"),
        ("stages=[train] actions.steer_values=8", "actions.steer_values"),
        ("stages=[train] world.spawn=sky", "world.spawn"),
        ("stages=[collect,pretrain] pretrain.epochs=three", "pretrain.epochs: expected an int"),
    ],
)
def test_a_bad_field_is_named_when_the_stages_are_planned(override, message):
    """The app plans its stages before any work (tests/test_app.py: the exit status and
    message on the command line, and nothing written)."""
    with pytest.raises(ConfigError, match=re.escape(message)):
        plan(composed(*override.split()))


def test_multi_town_training_deals_the_towns_over_the_actors_envs():
    single = rl_config(composed("encoder=dqn84"), None, "dqn84")
    multi = rl_config(composed("encoder=dqn84", "train_towns=[town02,town04,town05]"), None, "dqn84")
    assert single.towns == () and single.env.town.name == "town05"
    # apex.actors per town and the multi-town replay (the smoke scale's sizes)
    assert (single.apex.actors, single.agent.memory) == (2, 2000) and (multi.apex.actors, multi.agent.memory) == (
        6,
        4000,
    )
    dealt = [multi.env_of(stream).town.name for stream in range(multi.apex.streams)]
    assert dealt == ["town02", "town04", "town05"] * 2
    actor = build_actor(multi, 4)
    assert [env.unwrapped.world.town.spec.name for env in actor.envs] == ["town04"]
    # one training town is the single-town setting, and keyed as before multi-town training existed
    just_town05 = rl_config(composed("encoder=dqn84", "train_towns=[town05]"), None, "dqn84")
    assert agent_key(just_town05, "k") == agent_key(single, "k") != agent_key(multi, "k")


def test_an_agents_key_holds_what_changes_its_training_and_not_where_it_runs():
    def key(*overrides):
        return agent_key(rl_config(composed("encoder=explicit", *overrides), None, "explicit"), "k")

    assert key("apex=inline") != key("apex=process")  # the process backend's actors play one round staler
    assert (
        key("apex=process")
        == key("apex=process", "apex.actor_threads=2")
        == key("apex=process", "rl.encoder_runtime=torch")
    )
    assert key("world.reward.stop_profile=kinematic") != key()


def test_the_features_projection_is_keyed_only_where_set_and_only_for_the_frozen_features():
    def config(*overrides):
        return rl_config(composed("encoder=all", *overrides), "encoder.pt")

    projected = config("rl.state_projection=512")
    assert agent_key(config(), "k") == agent_key(config("rl.state_projection=0"), "k")  # the keys of earlier agents
    assert agent_key(projected, "k") != agent_key(config(), "k")
    assert (projected.state_size, projected.state_shape) == (512, config().state_shape)  # the replay keeps the features
    predicted = rl_config(composed("encoder=predicted", "rl.state_projection=256"), "encoder.pt", "predicted")
    assert predicted.agent.state_projection == 0  # the heads' affordances are not the features
    with pytest.raises(ConfigError, match="rl.state_projection: must be >= 0"):
        config("rl.state_projection=-1")


@pytest.mark.parametrize(("encoder", "torso"), [("explicit", "explicit"), ("dqn84", "dqn84")])
def test_the_frozen_encoders_fields_leave_a_torso_without_one_as_if_unset(encoder, torso):
    """A scale may preset the frozen encoder's precision and the features' projection: the
    oracle and the pixel torsos read no frozen encoder, and train and key as without them."""

    def config(*overrides):
        return rl_config(composed(f"encoder={encoder}", *overrides), None, torso)

    preset = config("rl.state_projection=256", "rl.encoder_precision=int8")
    assert (preset.agent.state_projection, preset.agent.encoder_precision) == (0, "fp32")
    assert preset.state_size == config().state_size
    assert agent_key(preset, "k") == agent_key(config(), "k")


@pytest.mark.parametrize("towns", ["[atlantis]", "[town02,town02]", "[]"])
def test_bad_training_towns_name_the_field(towns):
    with pytest.raises(ConfigError, match="train_towns"):
        rl_config(composed("encoder=dqn84", f"train_towns={towns}"), None, "dqn84")


def planned_keys(monkeypatch, *overrides: str) -> list[str]:
    """The cache keys of the world's entries that planning these stages names: the dataset, its
    test set, then the agent."""
    keys, world_key = [], cache.world_key
    monkeypatch.setattr(
        cache, "world_key", lambda config, rendered=False: keys.append(world_key(config, rendered)) or keys[-1]
    )
    plan(composed(*overrides))
    monkeypatch.setattr(cache, "world_key", world_key)
    return keys


def test_a_camera_change_rekeys_what_is_made_from_pixels_and_not_the_oracle(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    jobs = [
        ("stages=[collect,pretrain,train]", "encoder=all"),
        ("stages=[train]", "encoder=dqn84"),
        ("stages=[train]", "encoder=explicit"),
    ]
    before = [planned_keys(monkeypatch, *job) for job in jobs]
    monkeypatch.setattr(cache, "RENDERING_VERSION", cache.RENDERING_VERSION + 1)
    pixels_all, pixels_dqn, oracle = [planned_keys(monkeypatch, *job) for job in jobs]
    assert len(pixels_all) == 3 and not set(pixels_all) & set(before[0])
    assert pixels_dqn[-1] != before[1][-1] and oracle[-1] == before[2][-1]  # the agents


def test_an_agents_evaluation_is_keyed_by_the_camera_unless_the_agent_is_the_oracle(tmp_path):
    protocol = plan_evaluation(
        composed("evaluate.policies=[autopilot]", "evaluate.video_s=0"), tmp_path, None
    ).protocols[URBAN]
    for encoder, torso, sees in (("explicit", "explicit", False), ("dqn84", "dqn84", True), ("all", "frozen", True)):
        (tmp_path / encoder).mkdir()
        save_config(
            tmp_path / encoder,
            rl_config(composed(f"encoder={encoder}"), tmp_path / "encoder.pt" if torso == "frozen" else None, torso),
        )
        assert reads_pixels(PolicySpec("agent", agent=str(tmp_path / encoder)), protocol) == sees
    assert not reads_pixels(PolicySpec("autopilot"), protocol)
    assert reads_pixels(PolicySpec("autopilot"), replace(protocol, video_s=5.0))  # its film is drawn


def test_the_explicit_oracles_envs_observe_the_ground_truth_and_only_theirs():
    oracle = rl_config(composed("encoder=explicit"), None, "explicit")
    assert oracle.env.affordance_state and not rl_config(composed("encoder=dqn84"), None, "dqn84").env.affordance_state
    observation = build_actor(oracle, 0).obs[0]
    assert observation["affordances"].shape == oracle.state_shape


def test_the_predicted_torso_reads_the_all_encoder_trained_once_for_both():
    predicted, all_losses = (
        EncoderVariant.from_dict(OmegaConf.to_container(composed(f"encoder={name}").encoder))
        for name in ("predicted", "all")
    )
    assert predicted.supervised and predicted.rl_torso == "predicted"
    assert predicted.trained_by() == all_losses.trained_by()  # the same cache entry: one pretraining


def test_the_evaluation_of_an_oracle_gives_its_envs_the_ground_truth_with_its_noise(tmp_path):
    cfg = composed("encoder=explicit", "stages=[train,evaluate]", "oracle_noise=[0.5,3]")
    trained = rl_config(cfg, None, "explicit")
    assert trained.env.affordance_noise == (0.5, 3.0) and trained.env.key()["affordance_noise"] == [0.5, 3.0]
    oracle = plan_evaluation(cfg, tmp_path / "agent", trained.env).protocols[URBAN].env
    assert oracle.affordance_state and oracle.affordance_noise == (0.5, 3.0) and not oracle.pixels
    pixels = rl_config(composed("stages=[train,evaluate]"), tmp_path / "encoder.pt").env
    frozen = plan_evaluation(composed("stages=[train,evaluate]"), tmp_path / "agent", pixels).protocols[URBAN].env
    assert not frozen.affordance_state and frozen.affordance_noise == (0.0, 0.0) and frozen.pixels
    assert frozen.camera == replace(pixels.camera, weathers="test") and frozen.world.mode == "eval"


@pytest.mark.parametrize("noise", ["[0.5]", "[-1,2]", "3"])
def test_bad_oracle_noise_names_the_field(noise):
    with pytest.raises(ConfigError, match="oracle_noise"):
        rl_config(composed("encoder=explicit", f"oracle_noise={noise}"), None, "explicit")


def test_oracle_noise_on_an_agent_without_the_oracle_is_refused():
    with pytest.raises(ConfigError, match="oracle_noise: .*use encoder=explicit"):
        rl_config(composed("encoder=dqn84", "oracle_noise=[0.5,3]"), None, "dqn84")


def three_snapshots(tmp_path, *overrides: str):
    """(config, folder) of an oracle agent with random snapshots at steps 10, 20 and 30, taken
    after 2 s of RL a step, the first as by a run begun before wall times were kept."""
    config = rl_config(composed("encoder=explicit", "rl.snapshot_every=10", *overrides), None, "explicit")
    folder = tmp_path / "agent"
    folder.mkdir()
    save_config(folder, config)
    for step in (10, 20, 30):
        torch.manual_seed(step)
        save_snapshot(folder, step, make_network(config), config, None if step == 10 else 2.0 * step)
    return config, folder


def test_a_noisy_evaluation_samples_the_noise_from_the_episodes_seed_anew_every_update_every_decisions(tmp_path):
    """``evaluate.noisy``: the authors' test, the snapshots' noisy layers sampled; the same
    episode seed, the same draws; another cache entry than the greedy one, whose key is as it
    was before the option."""
    config, folder = three_snapshots(tmp_path)
    overrides = ("encoder=explicit", "stages=[evaluate]", "evaluate.policies=[agent]", f"evaluate.agent={folder}")
    greedy = plan_evaluation(composed(*overrides), tmp_path / "unused", None)
    noisy = plan_evaluation(composed(*overrides, "evaluate.noisy=true"), tmp_path / "unused", None)
    assert (greedy.policies[0].noisy, noisy.policies[0].noisy) == (False, True)
    observation = build_actor(config, 0).obs[0]

    def q_values(policy, seed: int, decisions: int) -> list[np.ndarray]:
        policy.reset(None, seed)
        seen = []
        for _ in range(decisions):
            seen.append(policy.q_values(observation))
            policy.act(observation)
        return seen

    first, again = (q_values(noisy.policies[0].build(), 7, config.agent.update_every + 1) for _ in range(2))
    assert all(np.array_equal(a, b) for a, b in zip(first, again))  # the episode's seed fixes the draws
    assert np.array_equal(first[0], first[config.agent.update_every - 1])  # one draw for update_every decisions
    assert not np.array_equal(first[0], first[config.agent.update_every])  # then the next
    assert not np.allclose(first[0], q_values(greedy.policies[0].build(), 7, 1)[0])
    protocol = greedy.protocols[URBAN]
    assert "noisy" not in evaluation_key(greedy.policies[0], protocol)["policy"]
    assert evaluation_key(noisy.policies[0], protocol)["policy"]["noisy"] is True


def test_evaluate_step_picks_the_bag_an_existing_agent_is_evaluated_at(tmp_path):
    """``evaluate.step`` ends the bag at an earlier snapshot than the last: the policy averages
    other networks, and its records are another cache entry; a step without a snapshot, or past
    the training this job runs, is named before any episode."""
    config, folder = three_snapshots(tmp_path)

    def planned(*overrides: str):
        cfg = composed(
            "encoder=explicit", "stages=[evaluate]", "evaluate.policies=[agent]", f"evaluate.agent={folder}", *overrides
        )
        return plan_evaluation(cfg, tmp_path / "unused", None)

    at_20, last = (planned(*o) for o in (["evaluate.step=20"], []))
    assert at_20.policies[0].step == 20 and last.policies[0].step is None
    observation = build_actor(config, 0).obs[0]
    q_20, q_last = (policy.build().q_values(observation) for policy in (at_20.policies[0], last.policies[0]))
    # the bag at 20: snapshots 10 and 20
    assert q_20.shape == (2, config.actions.n) and q_last.shape == (3, config.actions.n)
    assert not np.allclose(q_20[-1], q_last[-1])
    protocol = last.protocols[URBAN]
    assert evaluation_key(at_20.policies[0], protocol) != evaluation_key(last.policies[0], protocol)
    assert evaluation_key(replace(at_20.policies[0], step=30), protocol) == evaluation_key(last.policies[0], protocol)
    assert AgentPolicy(folder, 20, "none").members == [20]

    with pytest.raises(
        ConfigError, match=re.escape("evaluate.step: no snapshot at step 25; the agent has [10, 20, 30]")
    ):
        planned("evaluate.step=25")
    with pytest.raises(ConfigError, match="evaluate.step: an actor step"):
        planned("evaluate.step=late")
    with pytest.raises(ConfigError, match=re.escape("evaluate.step: 2000000 is past the training's end (rl.steps=")):
        plan_evaluation(
            composed("encoder=explicit", "stages=[train,evaluate]", "evaluate.step=2000000"), folder, config.env
        )


def test_curve_at_picks_the_bags_the_report_reads_at_those_fractions_of_the_training(tmp_path):
    """``evaluate.curve_at``: for each fraction f, the last snapshot at or before f x rl.steps
    (the point the stability table reads at f), once; a fraction outside (0, 1], or one before
    the first snapshot, is named before any episode."""
    config, folder = three_snapshots(tmp_path, "rl.steps=30")
    assert curve_steps(folder, None) == [10, 20, 30]
    assert curve_steps(folder, (0.5, 1.0)) == [10, 30]  # 15 -> the snapshot at 10
    assert curve_steps(folder, (0.7, 0.9)) == [20]  # 21 and 27 -> both at 20, evaluated once
    with pytest.raises(ConfigError, match=re.escape("evaluate.curve_at: 0.2 x rl.steps=30 is step 6, before")):
        curve_steps(folder, (0.2,))
    with pytest.raises(ConfigError, match=re.escape("evaluate.curve_at: [0.01] x rl.steps=1000 is before the first")):
        cfg = composed(
            "encoder=explicit",
            "rl.steps=1000",
            "rl.snapshot_every=100",
            "evaluate.curves=true",
            "evaluate.curve_at=[0.01,1]",
        )
        plan_evaluation(cfg, tmp_path / "unused", config.env)  # this job's agent, to be trained: named before it is
    with pytest.raises(
        ConfigError, match=re.escape("evaluate.curve_at: the points of the curves; set evaluate.curves")
    ):
        plan_evaluation(composed("encoder=explicit", "evaluate.curve_at=[0.5]"), tmp_path / "unused", config.env)
    for bad in ("[0.0]", "[0.5,1.5]", "[]", "[half]", "0.5"):
        with pytest.raises(ConfigError, match=re.escape("evaluate.curve_at: a list of fractions")):
            cfg = composed(
                "encoder=explicit", "stages=[evaluate]", f"evaluate.agent={folder}", f"evaluate.curve_at={bad}"
            )
            plan_evaluation(cfg, tmp_path / "unused", None)


def test_the_curves_at_their_fractions_are_logged_and_the_last_is_the_rows_evaluation(tmp_path):
    """The app with ``evaluate.curve_at=[0.5,1.0]`` logs curve_<metric> at the bags of steps 10
    and 30 only; with ``curve_runs`` equal to ``runs``, the point at the end is the row's own
    evaluation, read from the cache: two evaluations in all, not three."""
    _, folder = three_snapshots(tmp_path, "rl.steps=30")
    done = app(
        tmp_path,
        "encoder=explicit",
        "stages=[evaluate]",
        "town=town02",
        f"evaluate.agent={folder}",
        "evaluate.policies=[agent]",
        "evaluate.highway=false",
        "evaluate.scenarios=[0]",
        "evaluate.runs=1",
        "evaluate.workers=1",
        "evaluate.timeout_s=5",
        "evaluate.curves=true",
        "evaluate.curve_at=[0.5,1.0]",
        "evaluate.curve_runs=1",
        env={"OMP_NUM_THREADS": "1"},
    )
    assert done.returncode == 0, done.stderr
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (run_id,) = mlflow.search_runs(experiment_names=["ia_bench"])["run_id"]
    history = mlflow.MlflowClient().get_metric_history(run_id, "curve_inters_pct")
    assert sorted(m.step for m in history) == [10, 30]
    wall = mlflow.MlflowClient().get_metric_history(run_id, "curve_rl_wall_s")
    assert [(m.step, m.value) for m in wall] == [(30, 60.0)]  # the snapshot at 10 has no wall time
    assert len(list((tmp_path / ".ia_bench_cache").glob("evaluation/*/records.csv"))) == 2
