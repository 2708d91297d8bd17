"""The test protocol: metrics pinned on hand-made records, snapshot bagging, suites, and the
protocol's episodes (seeded, the same with any number of worker processes)."""

from __future__ import annotations

from dataclasses import replace

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import CROSS

import ia_bench.evaluation.protocol as protocol_module
from ia_bench.bench.rl import save_random_encoder, stage_config
from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec, UrbanDrivingEnv
from ia_bench.evaluation.episode import run_episode
from ia_bench.evaluation.metrics import aggregate
from ia_bench.evaluation.policies import BAG_SIZE, AgentPolicy, PolicySpec, bag, bagged_control
from ia_bench.evaluation.protocol import Protocol, evaluate
from ia_bench.evaluation.suites import Suite, load_suite
from ia_bench.pipeline import cache, termination
from ia_bench.pipeline.evaluate import blind, cached_evaluation, evaluation_key, trained_otherwise
from ia_bench.pipeline.stages import composed_rl_config
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.learner import make_network
from ia_bench.rl.snapshots import save_config, save_snapshot
from ia_bench.sealed import CorruptFile
from ia_bench.sim.scenario import Scenario
from ia_bench.sim.spec import WorldSpec, town_spec
from ia_bench.sim.town import build_town
from ia_bench.vocab import Manoeuvre


def record(**fields) -> dict:
    base = {
        "intersections_crossed": 10,
        "intersections_total": 10,
        "lights_passed": 10,
        "red_lights": 0,
        "collisions_vehicle": 0,
        "collisions_pedestrian": 0,
        "collisions_static": 0,
        "pedestrians_encountered": 0,
        "pedestrians_passed": 0,
        "mean_abs_rotation_deg": 1.0,
        "distance_m": 1000.0,
        "reason": "route_complete",
    }
    return base | fields


def test_metrics_on_hand_made_episodes():
    table = pd.DataFrame(
        [
            record(),  # a perfect episode
            record(
                intersections_crossed=3, red_lights=1, lights_passed=4, reason="collision_static", distance_m=300.0
            ),  # ran a red
            record(
                intersections_crossed=5,
                lights_passed=6,
                pedestrians_encountered=3,
                pedestrians_passed=2,
                collisions_pedestrian=1,
                mean_abs_rotation_deg=4.0,
            ),  # hit one of the three pedestrians it met
        ]
    )
    m = aggregate(table)
    assert m["inters_pct"] == pytest.approx((100 + 30 + 50) / 3)  # mean over episodes, not pooled
    assert m["tl_pct"] == pytest.approx(100 * (20 - 1) / 20)
    assert m["ped_pct"] == pytest.approx(100 * 2 / 3)
    assert m["osc_deg"] == pytest.approx(2.0) and m["distance_m"] == pytest.approx(2300 / 3)
    assert m["infractions"] == 2 and m["termination_route_complete"] == 2 and m["termination_collision_static"] == 1
    assert np.isnan(aggregate(pd.DataFrame([record(pedestrians_passed=0)]))["ped_pct"])  # nobody met: no score


def test_inters_by_manoeuvre_counts_the_crossed_and_the_one_an_episode_failed_before():
    L, R, S = Manoeuvre.LEFT, Manoeuvre.RIGHT, Manoeuvre.STRAIGHT
    suite = Suite(
        "hand_made", "town05", 1, (Scenario("r0c0:E", orders=(L, R, S)), Scenario("r1c1:N", orders=(R, L, L)))
    )
    table = pd.DataFrame(
        [
            record(
                scenario=0, intersections_crossed=3, intersections_total=3
            ),  # the route complete: L, R and S crossed
            record(
                scenario=0, intersections_crossed=1, intersections_total=3, reason="collision_static"
            ),  # L crossed, ended before R
            record(
                scenario=1, intersections_crossed=0, intersections_total=3, reason="lost_route"
            ),  # failed its first R
            record(
                scenario=1, intersections_crossed=2, intersections_total=3, reason="timeout"
            ),  # R, L crossed; the time limit is no failure
        ]
    )
    m = aggregate(table, suite)
    assert (m["inters_left_attempted"], m["inters_right_attempted"], m["inters_straight_attempted"]) == (3, 4, 1)
    assert m["inters_left_pct"] == 100 and m["inters_right_pct"] == 50 and m["inters_straight_pct"] == 100
    assert m["inters_pct"] == pytest.approx((100 + 100 / 3 + 0 + 200 / 3) / 4)  # the mean over episodes is unchanged
    failed_its_first_turn = aggregate(table.iloc[2:3], suite)
    assert failed_its_first_turn["inters_left_attempted"] == 0 and np.isnan(failed_its_first_turn["inters_left_pct"])
    assert failed_its_first_turn["inters_right_pct"] == 0
    assert "inters_left_pct" not in aggregate(table)  # no suite, no split


def test_oscillation_is_the_mean_absolute_rotation_to_the_road_of_a_weaving_drive():
    env = UrbanDrivingEnv(CROSS, {"vehicles": 0, "pedestrians": 0}, {"mode": "eval"}, {"resolution": 64})
    rotations = []

    class Weaving:  # throttle on, steering in a slow sine: a known oscillation
        def reset(self, env, seed):
            self.t = 0

        def act(self, observation):
            self.t += 1
            return np.array([0.03 * np.sin(self.t / 6.0), 0.5, 0.0])

    policy = Weaving()
    original = env.step

    def step(action):
        out = original(action)
        rotations.append(abs(out[4]["affordances"]["rotation"]))
        return out

    env.step = step
    result = run_episode(env, policy, Scenario("r1c0:E", orders=()), seed=0, max_steps=150)
    assert result.reason == "duration" and result.steps == 150
    assert result.mean_abs_rotation_deg == pytest.approx(np.degrees(np.mean(rotations)), rel=1e-3)
    assert 1.0 < result.mean_abs_rotation_deg < 30.0


def test_bagging_modes_and_the_release_brake_rule():
    actions = ActionSet.preset("steer9")  # 9 steering values x {0, 0.5, 1 throttle, brake}
    q = np.zeros((3, actions.n))
    q[0, 9 * 2 + 8], q[1, 9 * 3 + 0], q[2, 9 * 3 + 4] = (
        1.0,
        1.0,
        1.0,
    )  # full left at throttle 1; brake + right; brake straight
    steer = actions.steering_grid()
    release = bagged_control(q, actions, 0.0, "release")
    assert release == pytest.approx([(steer[8] + steer[0] + steer[4]) / 3, 1.0 / 3, 2 / 3])  # 2 of 3 brake: brake 2/3
    q[1, 9 * 3 + 0] = 0.0  # now one of three brakes: no brake at all
    q[1, 9 * 1 + 4] = 1.0
    assert bagged_control(q, actions, 0.0, "release")[2] == 0.0
    q_mean = np.array([[0.0, 3.0, 0.0], [2.0, 0.0, 0.0], [2.0, 0.0, 0.0]])  # argmax of the mean: 0; of each: 1, 0, 0
    three = ActionSet(steer_values=3)
    assert bagged_control(np.pad(q_mean, ((0, 0), (0, 9))), three, 0.0, "q_mean") == pytest.approx(
        three.control(np.array([0]), np.zeros(1))[0]
    )
    assert bagged_control(np.pad(q_mean, ((0, 0), (0, 9))), three, 0.0, "none") == pytest.approx(
        three.control(np.array([0]), np.zeros(1))[0]
    )


def test_a_bag_is_the_last_three_snapshots_and_a_gap_is_an_error():
    assert bag([100, 200, 300, 400], every=100, step=400) == [200, 300, 400]
    assert bag([100, 200], every=100, step=200) == [100, 200]  # the start of training: a smaller bag
    assert bag([104, 208, 300], every=100, step=300) == [104, 208, 300]  # taken on the first round past each multiple
    with pytest.raises(ConfigError, match="near steps \\[200\\]"):
        bag([100, 300, 400], every=100, step=400)
    with pytest.raises(ConfigError, match="no snapshot at step 500"):
        bag([100, 200], every=100, step=500)


def test_suites_are_validated_against_their_town(tmp_path):
    town = build_town(town_spec("town02"))
    suite = load_suite("town02", town)  # the shipped suite: 10 scenarios of 10 orders
    assert len(suite.scenarios) == 10 and all(len(s.orders) == 10 for s in suite.scenarios) and suite.version >= 1
    (tmp_path / "empty.yaml").write_text("town: town02\nscenarios: []\n")
    with pytest.raises(ConfigError, match="empty.yaml: the suite has no scenarios"):
        load_suite("empty", folder=tmp_path)
    (tmp_path / "nowhere.yaml").write_text("town: town02\nscenarios:\n- {start: 'r9c9:E', orders: [left]}\n")
    with pytest.raises(ConfigError, match="nowhere.yaml: scenario 0: .*r9c9"):
        load_suite("nowhere", town, folder=tmp_path)
    (tmp_path / "impossible.yaml").write_text("town: town02\nscenarios:\n- {start: 'r0c0:E', orders: [right]}\n")
    with pytest.raises(
        ConfigError, match="impossible.yaml: scenario 0: scenario.orders\\[0\\]: right is impossible at r0c1"
    ):
        load_suite("impossible", town, folder=tmp_path)
    (tmp_path / "typo.yaml").write_text("town: town02\nscenarios:\n- {start: 'r0c0:E', orders: [left, fly]}\n")
    with pytest.raises(ConfigError, match="typo.yaml: scenario 0.orders: unknown manoeuvre 'fly'"):
        load_suite("typo", folder=tmp_path)
    with pytest.raises(ConfigError, match="a suite of town 'town02', evaluated in 'town05'"):
        suite.validate(build_town(town_spec("town05")), "town02.yaml")


def _protocol(workers: int) -> Protocol:
    suite = load_suite("town02")
    env = EnvSpec.from_dict(
        {
            "town": "town02",
            "traffic": {"vehicles": 5, "pedestrians": 5},
            "world": {"mode": "eval", "eval_timeout_s": 8.0},
            "camera": {"resolution": 64, "weathers": "test"},
        }
    )
    return Protocol(suite, env, runs=2, scenarios=(0,), seed=4, workers=workers)


def test_the_protocol_is_seeded_and_the_same_with_worker_processes():
    inline, _ = evaluate(PolicySpec("random", actions=ActionSet.preset("steer9")), _protocol(workers=1))
    parallel, _ = evaluate(PolicySpec("random", actions=ActionSet.preset("steer9")), _protocol(workers=2))
    timing = ["wall_s", "steps_per_s"]
    pd.testing.assert_frame_equal(inline.drop(columns=timing), parallel.drop(columns=timing))
    assert list(inline["run"]) == [0, 1] and inline["seed"].nunique() == 2  # two runs, two draws of weather and traffic
    assert set(inline["weather"]) <= {"fog", "dusk", "night", "low_sun"}
    expert, _ = evaluate(PolicySpec("autopilot"), _protocol(workers=1))
    assert expert["distance_m"].mean() > inline["distance_m"].mean()


def test_the_reference_rows_drive_blind_and_are_shared_by_the_oracles_protocol_and_a_pixel_agents():
    pixel_agents = _protocol(workers=1)
    oracles = replace(pixel_agents, env=replace(pixel_agents.env, affordance_state=True, pixels=False))
    timing = ["wall_s", "steps_per_s"]
    for kind in ("autopilot", "random"):
        policy = PolicySpec(kind, actions=ActionSet.preset("steer9"))
        seen, _ = evaluate(policy, pixel_agents)
        unseen, _ = evaluate(policy, blind(pixel_agents))
        pd.testing.assert_frame_equal(seen.drop(columns=timing), unseen.drop(columns=timing))  # frames change nothing
        assert evaluation_key(policy, blind(oracles)) == evaluation_key(policy, blind(pixel_agents))
        assert evaluation_key(policy, blind(pixel_agents)) == evaluation_key(policy, pixel_agents)  # rows cached before
    assert blind(oracles).env == replace(pixel_agents.env, pixels=False)


def test_the_benchmarks_suite_fields_key_only_the_benchmarks_evaluations():
    """A goal, a time limit, a collision rule (the CARLA benchmark's) key its evaluations; a
    town's suite, which has none, keeps the key its records were cached under before them."""
    urban = _protocol(workers=1)
    policy = PolicySpec("autopilot")
    suite = evaluation_key(policy, urban)["protocol"]["suite"]
    assert not {"time_limits_s", "collision_ends"} & set(suite)
    assert all("goal_s" not in scenario for scenario in suite["scenarios"])
    first = replace(urban.suite.scenarios[0], goal_s=40.0)
    task = replace(urban.suite, scenarios=(first, *urban.suite.scenarios[1:]), time_limits_s=(60.0,) * 10)
    for changed in (task, replace(urban.suite, collision_ends=True)):
        assert evaluation_key(policy, replace(urban, suite=changed)) != evaluation_key(policy, urban)
    keyed = evaluation_key(policy, replace(urban, suite=task))["protocol"]["suite"]
    assert keyed["time_limits_s"] == (60.0,) * 10 and keyed["scenarios"][0]["goal_s"] == 40.0


def test_bad_protocol_inputs_name_the_field():
    with pytest.raises(ConfigError, match="evaluate.scenarios: \\[12\\]"):
        Protocol(load_suite("town02"), EnvSpec.from_dict({"town": "town02"}), scenarios=(12,)).episodes()
    with pytest.raises(ConfigError, match="evaluate.policies: unknown policy 'human'"):
        PolicySpec("human")
    with pytest.raises(ConfigError, match="evaluate.bagging"):
        PolicySpec("agent", "x", bagging="vote")
    for bad in (0, 2.5, True):
        with pytest.raises(ConfigError, match="evaluate.episodes_per_worker: an integer >= 1"):
            Protocol(load_suite("town02"), EnvSpec.from_dict({"town": "town02"}), episodes_per_worker=bad).episodes()


@pytest.mark.slow  # Ray's start and its workers' imports
def test_the_protocol_on_ray_gives_the_same_records():
    ray = pytest.importorskip("ray")
    try:
        on_ray, _ = evaluate(
            PolicySpec("random", actions=ActionSet.preset("steer9")), replace(_protocol(workers=2), backend="ray")
        )
    finally:
        ray.shutdown()
    inline, _ = evaluate(PolicySpec("random", actions=ActionSet.preset("steer9")), _protocol(workers=1))
    timing = ["wall_s", "steps_per_s"]
    pd.testing.assert_frame_equal(inline.drop(columns=timing), on_ray.drop(columns=timing))


def test_the_first_episode_is_filmed_on_request():
    _, video = evaluate(PolicySpec("autopilot"), replace(_protocol(workers=1), runs=1, video_s=1.0), "filmed")
    assert video is not None and video.name == "filmed.mp4" and video.stat().st_size > 1000


def test_a_dropped_sigterm_ends_an_evaluation_at_its_next_episode_which_then_resumes(
    tmp_path, monkeypatch, sigterm_dropped
):
    episodes, driven = [], protocol_module._episodes  # the groups driven: one episode each for a random policy
    monkeypatch.setattr(protocol_module, "_episodes", lambda *job: episodes.append(job) or driven(*job))
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    policy = PolicySpec("random", actions=ActionSet.preset("steer9"))
    with mlflow.start_run(), pytest.raises(termination.Terminated):
        cached_evaluation(policy, _protocol(workers=1), "random", tmp_path / "killed")
    assert len(episodes) == 1 and not list(tmp_path.glob("killed/evaluation/*/records.csv"))  # of the protocol's 2
    termination.install()  # the SIGTERM handled: the same command again
    with mlflow.start_run():
        resumed, _ = cached_evaluation(policy, _protocol(workers=1), "random", tmp_path / "killed")
        assert len(episodes) == 2  # only the episode the kill left
        whole, _ = cached_evaluation(policy, _protocol(workers=1), "random", tmp_path / "whole")
    timing = ["wall_s", "steps_per_s"]
    # as one uninterrupted evaluation
    pd.testing.assert_frame_equal(resumed.drop(columns=timing), whole.drop(columns=timing))
    assert not list(tmp_path.glob("killed/evaluation/*/records.partial"))


def test_cached_records_are_not_read_back_once_the_worlds_behaviour_changes(tmp_path, monkeypatch, capsys):
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    policy, protocol = PolicySpec("random", actions=ActionSet.preset("steer9")), replace(_protocol(workers=1), runs=1)
    with mlflow.start_run():
        first, _ = cached_evaluation(policy, protocol, "random", tmp_path)
        again, _ = cached_evaluation(policy, protocol, "random", tmp_path)
        assert capsys.readouterr().err.count("from the cache") == 1
        pd.testing.assert_frame_equal(first, again)
        monkeypatch.setattr(cache, "BEHAVIOUR_VERSION", cache.BEHAVIOUR_VERSION + 1)
        cached_evaluation(policy, protocol, "random", tmp_path)
        assert "from the cache" not in capsys.readouterr().err
    assert len(list(tmp_path.glob("evaluation/*/records.csv"))) == 2


def test_corrupt_evaluation_records_fail_instead_of_being_reported(tmp_path):
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    policy, protocol = PolicySpec("random", actions=ActionSet.preset("steer9")), replace(_protocol(workers=1), runs=1)
    with mlflow.start_run():
        cached_evaluation(policy, protocol, "random", tmp_path)
        [records] = tmp_path.glob("evaluation/*/records.csv")
        table = pd.read_csv(records)
        table.loc[0, "red_lights"] += 1  # one number changed on disk
        table.to_csv(records, index=False)
        with pytest.raises(CorruptFile, match=f"{records}: its bytes do not match"):
            cached_evaluation(policy, protocol, "random", tmp_path)


def test_an_agent_trained_under_other_world_options_says_which():
    trained = WorldSpec.from_dict(
        {"mode": "train", "eval_timeout_s": 900.0, "reward": {"stop_profile": "kinematic", "angle_term": False}}
    )
    job = WorldSpec.from_dict({"mode": "eval", "eval_timeout_s": 300.0, "reward": {"angle_term": False}})
    assert trained_otherwise(trained, job) == {
        "world.reward.stop_profile": "kinematic"
    }  # not the mode, nor the time limit
    assert trained_otherwise(job, job) == {}


def _random_int8_agent(folder) -> AgentPolicy:
    """A greedy bag of 3 random snapshots on a random frozen encoder in int8, at the smoke sizes."""
    encoder = folder / "encoder.pt"
    config = stage_config("smoke", "town02", encoder, ("rl.encoder_precision=int8",))
    save_random_encoder(encoder, config)
    save_config(folder, config)
    for k in range(1, BAG_SIZE + 1):
        torch.manual_seed(k)
        save_snapshot(folder, k * config.agent.snapshot_every, make_network(config), config)
    return AgentPolicy(folder)


def test_an_agents_episodes_in_lockstep_get_the_records_they_get_one_at_a_time(tmp_path):
    """evaluate.episodes_per_worker: a worker drives a greedy agent's episodes together, its
    frozen encoder once a step on all their observations, and every record is the one that
    episode gets driven alone; the evaluation's cache key does not change with it."""
    policy = _random_int8_agent(tmp_path)
    base = replace(_protocol(workers=1), env=replace(policy.config.env, world=_protocol(1).env.world), runs=3)
    spec = PolicySpec("agent", str(tmp_path))
    alone, _ = evaluate(spec, base)
    together, _ = evaluate(spec, replace(base, episodes_per_worker=3))
    timing = ["wall_s", "steps_per_s"]
    pd.testing.assert_frame_equal(alone.drop(columns=timing), together.drop(columns=timing))
    assert evaluation_key(spec, base) == evaluation_key(spec, replace(base, episodes_per_worker=3))
    assert [len(g) for g in protocol_module.groups_of(spec, replace(base, episodes_per_worker=2), [0, 1, 2])] == [2, 1]
    assert [
        len(g)
        for g in protocol_module.groups_of(PolicySpec("autopilot"), replace(base, episodes_per_worker=2), [0, 1, 2])
    ] == [1, 1, 1]


def test_a_pixel_agents_episodes_decided_together_get_the_controls_each_gets_alone(tmp_path):
    """Figure 7's RL-only torsos differ between snapshots, so the bag is not stacked: its
    networks decide one row at a time, and a batch of observations gets each its own control."""
    config = composed_rl_config(["scale=smoke", "town=town02", "encoder=dqn84"], None)
    save_config(tmp_path, config)
    for k in range(1, BAG_SIZE + 1):
        torch.manual_seed(k)
        save_snapshot(tmp_path, k * config.agent.snapshot_every, make_network(config), config)
    policy = AgentPolicy(tmp_path)
    observations = [config.env.make().reset(seed=seed)[0] for seed in range(3)]
    alone = np.stack([policy.q_values(o) for o in observations], axis=1)  # (M, 3, A)
    assert policy.stacked is None and not np.array_equal(alone[:, 0], alone[:, 1])  # the rows differ
    assert np.array_equal(policy._batch_q_values(observations), alone) and policy._batch_exact
    assert len(policy.act_together(observations)) == 3


def test_act_together_reads_one_by_one_where_a_batch_would_change_a_row(tmp_path, capsys):
    """Where the observer does not give a batch what it gives each row alone, the controls are
    still each episode's own: the episodes are decided one by one from then on, and it says so."""
    policy = _random_int8_agent(tmp_path)
    envs = [policy.config.env.make() for _ in range(3)]
    observations = [env.reset(seed=seed)[0] for seed, env in enumerate(envs)]
    alone = [policy.act(o) for o in observations]
    exact = policy.observe
    policy.observe = lambda batch: exact(batch) + (len(batch) > 1)  # a batch shifts every feature
    assert all(np.array_equal(a, t) for a, t in zip(alone, policy.act_together(observations)))
    assert "decided one by one" in capsys.readouterr().err
    assert all(np.array_equal(a, t) for a, t in zip(alone, policy.act_together(observations)))
    policy.observe = exact
    with pytest.raises(ValueError, match="noisy agent"):
        AgentPolicy(tmp_path, noisy=True).act_together(observations)
