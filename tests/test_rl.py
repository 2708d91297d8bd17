"""The RL phase's pieces at a tiny scale: action sets, noisy layers, the conditional IQN, its
loss, the learner, an actor's chunks, and the Ape-X loop inline (deterministic, resumable)."""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import CROSS

from ia_bench import sealed
from ia_bench.affordance.model import AffordanceModel, EncoderVariant
from ia_bench.affordance.train import save_model
from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec
from ia_bench.evaluation.check import drive
from ia_bench.evaluation.check import main as check_main
from ia_bench.rl import inputs
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.apex import train
from ia_bench.rl.backends import InlineBackend, ProcessBackend
from ia_bench.rl.inputs import make_torso
from ia_bench.rl.learner import Learner, as_tensors, make_network
from ia_bench.rl.loss import iqn_loss, quantile_huber_loss
from ia_bench.rl.networks import ConditionalIQN, NoisyLinear, StackedIQN
from ia_bench.rl.optim import FusedRAdam
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.snapshots import Checkpoint, load_config, load_snapshot, snapshot_wall_s
from ia_bench.rl.spec import ActorConfig, AgentSpec, ApexSpec
from ia_bench.vocab import Command

TINY = AgentSpec(
    hidden=32,
    branch_hidden=16,
    embedding=8,
    n_taus=8,
    n_target_taus=8,
    k_taus=4,
    memory=600,
    learn_start=64,
    target_update=64,
    steps=400,
    snapshot_every=200,
    checkpoint_every=200,
    batch_size=16,
    lr=1e-3,
)


def test_the_released_action_layout():
    actions = ActionSet.preset("steer27")
    assert actions.n == 108 and ActionSet.preset("steer9").n == 36
    controls = actions.control(np.array([0, 13, 26, 27 + 13, 54 + 26, 81 + 13]), np.zeros(6))
    np.testing.assert_allclose(controls[:, 0], [-0.6, 0.0, 0.6, 0.0, 0.6, 0.0])  # (a mod 27 - 13) * 0.6 / 13
    np.testing.assert_allclose(controls[:, 1], [0.0, 0.0, 0.0, 0.5, 1.0, 0.0])
    np.testing.assert_allclose(controls[:, 2], [0, 0, 0, 0, 0, 1])
    with pytest.raises(ValueError, match=r"in \[0, 108\)"):
        actions.control(np.array([108]), np.zeros(1))


def test_derivative_steering_changes_the_previous_command():
    actions = ActionSet.preset("derivative27")
    controls = actions.control(np.array([26, 0, 13, 26]), np.array([0.0, 0.3, 0.3, 0.55]))
    np.testing.assert_allclose(controls[:, 0], [0.1, 0.2, 0.3, 0.6])  # +0.1, -0.1, +0, then clipped at max_steer


def test_a_bad_action_set_names_the_field():
    with pytest.raises(ConfigError, match="actions.steer_values"):
        ActionSet.from_dict({"steer_values": 8})


def test_noisy_layers_resample_their_noise_and_are_exact_in_eval():
    layer = NoisyLinear(5, 3, std_init=0.5)
    x = torch.randn(2, 5)
    layer.reset_noise(torch.Generator().manual_seed(0))
    first = layer(x)
    layer.reset_noise(torch.Generator().manual_seed(1))
    assert not torch.allclose(first, layer(x))
    layer.eval()
    torch.testing.assert_close(layer(x), x @ layer.weight_mu.T + layer.bias_mu)


def test_a_network_draws_each_noisy_layer_its_own_factorised_noise_from_its_generator():
    """One draw split over every layer's (in, out) vectors: each layer gets its own slice, the
    same seed the same noise, and e = f(x)^2 sgn(f(x)) is standard normal over all of them."""
    net = ConditionalIQN(9, 64, hidden=32, branch_hidden=16)

    def noise(seed: int) -> list[torch.Tensor]:
        net.reset_noise(torch.Generator().manual_seed(seed))
        return [v.clone() for layer in net.noisy_layers() for v in (layer.epsilon_in, layer.epsilon_out)]

    first, again, other = noise(0), noise(0), noise(1)
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not any(torch.equal(a, b) for a, b in zip(first, other))
    assert not torch.equal(net.branches[0][0].epsilon_in, net.branches[1][0].epsilon_in)  # same size, own slice
    e = torch.cat([f * f.abs() for f in first])  # back to the normal draw
    assert e.numel() > 1000 and abs(float(e.mean())) < 0.1 and abs(float(e.std()) - 1.0) < 0.1


def test_noisy_layers_give_the_same_output_without_gradients_as_with():
    """Without autograd (actors, targets, the double-Q selection) the noisy weights are formed
    once and reused; with it, formed each call for the gradient (eq. 10-11): the same function."""
    layer = NoisyLinear(7, 4, std_init=0.5)
    layer.reset_noise(torch.Generator().manual_seed(0))
    x = torch.randn(3, 2, 7)
    weight = layer.weight_mu + layer.weight_sigma * torch.outer(layer.epsilon_out, layer.epsilon_in)
    expected = x @ weight.T + layer.bias_mu + layer.bias_sigma * layer.epsilon_out
    with torch.no_grad():
        torch.testing.assert_close(layer(x), expected)
    torch.testing.assert_close(layer(x), expected)
    assert layer(x).requires_grad


def test_a_pass_without_gradients_reuses_the_noisy_weights_the_gradient_pass_formed(monkeypatch):
    """The learner's double-Q selection pass follows its gradient pass with the same noise and
    weights: the (out, in) noisy weights are formed once for both, then again after a new draw."""
    formed = []
    form = NoisyLinear._formed
    monkeypatch.setattr(NoisyLinear, "_formed", lambda self: formed.append(1) or form(self))
    layer = NoisyLinear(6, 3, std_init=0.5)
    layer.reset_noise(torch.Generator().manual_seed(0))
    x = torch.randn(4, 6)
    with_grad = layer(x)
    with torch.no_grad():
        torch.testing.assert_close(layer(x), with_grad.detach())
    assert len(formed) == 1
    layer.reset_noise(torch.Generator().manual_seed(1))
    with torch.no_grad():
        layer(x)
    assert len(formed) == 2


def test_noisy_weights_formed_without_gradients_follow_new_noise_and_new_weights():
    """The reused noisy weights are formed again after a noise draw, an optimiser step or a
    load_state_dict, never stale."""
    layer = NoisyLinear(6, 3, std_init=0.5)
    x = torch.randn(4, 6)

    def exact() -> torch.Tensor:
        weight = layer.weight_mu + layer.weight_sigma * torch.outer(layer.epsilon_out, layer.epsilon_in)
        return x @ weight.T + layer.bias_mu + layer.bias_sigma * layer.epsilon_out

    layer.reset_noise(torch.Generator().manual_seed(0))
    with torch.no_grad():
        first = layer(x)
        torch.testing.assert_close(layer(x), first)  # reused
    layer.reset_noise(torch.Generator().manual_seed(1))
    with torch.no_grad():
        torch.testing.assert_close(layer(x), exact())
    optimiser = torch.optim.SGD(layer.parameters(), lr=0.5)
    layer(x).sum().backward()
    optimiser.step()
    with torch.no_grad():
        torch.testing.assert_close(layer(x), exact())
    other = NoisyLinear(6, 3, std_init=0.5)
    layer.load_state_dict(other.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(layer(x), exact())


def test_stacked_snapshots_give_each_snapshots_own_q_values():
    torch.manual_seed(0)
    networks = [
        ConditionalIQN(actions=5, state_size=12, hidden=8, branch_hidden=6, embedding=4).eval() for _ in range(3)
    ]
    stacked = StackedIQN(networks)
    x, speed, steer = torch.randn(4, 12), torch.rand(4, 4), torch.rand(4, 4)
    command, taus = torch.tensor([3, 0, 3, 5]), torch.rand(4, 7)
    with torch.no_grad():
        expected = torch.stack([net.q_values(x, speed, steer, command, taus) for net in networks])  # (3, 4, 5)
        torch.testing.assert_close(stacked.q_values(x, speed, steer, command, taus), expected)
        taus.copy_(torch.rand(4, 7))  # other taus in the same tensor: phi(tau) is not the cached one
        expected = torch.stack([net.q_values(x, speed, steer, command, taus) for net in networks])
        torch.testing.assert_close(stacked.q_values(x, speed, steer, command, taus), expected)
    pixels = ConditionalIQN(
        actions=5, state_size=3136, hidden=8, branch_hidden=6, embedding=4, torso=make_torso("dqn84", 84)
    )
    with pytest.raises(ValueError, match="torsos have weights of their own"):
        StackedIQN([pixels])


@pytest.mark.parametrize("torso, projection", [("frozen", 16), ("explicit", 0)])
def test_stacked_snapshots_stack_a_one_layer_torso_too(torso, projection):
    """The frozen features' projection (rl.state_projection) and the affordances' widening differ
    between snapshots: each snapshot's Q-values read its own torso's layer."""
    torch.manual_seed(0)
    size, stored = inputs.state_size(torso, 2, projection), inputs.state_shape(torso, 64, 2)
    networks = [ConditionalIQN(5, size, 8, 6, 4, torso=make_torso(torso, 64, 2, projection)).eval() for _ in range(3)]
    stacked = StackedIQN(networks)
    x, speed, steer = torch.randn(4, *stored).half(), torch.rand(4, 4), torch.rand(4, 4)
    command, taus = torch.tensor([3, 0, 3, 5]), torch.rand(4, 7)
    with torch.no_grad():
        expected = torch.stack([net.q_values(x, speed, steer, command, taus) for net in networks])  # (3, 4, 5)
        torch.testing.assert_close(stacked.q_values(x, speed, steer, command, taus), expected)


@pytest.mark.parametrize("batch", [2, 4, 6, 9])
def test_a_stacked_row_gets_what_it_gets_alone_in_any_batch(batch):
    """The protocol decides a worker's episodes together: each row's Q-values are bitwise those
    of the row alone, at the mini scale's sizes (2048 features projected to 256, 8 taus)."""
    torch.manual_seed(0)
    size, stored = inputs.state_size("frozen", 2, 256), inputs.state_shape("frozen", 64, 2)
    torso = [make_torso("frozen", 64, 2, 256) for _ in range(3)]
    networks = [ConditionalIQN(27, size, 256, 128, torso=t).eval() for t in torso]
    stacked = StackedIQN(networks)
    x, speed, steer = torch.randn(batch, *stored).half(), torch.rand(batch, 4), torch.rand(batch, 4)
    command, taus = torch.randint(len(Command), (batch,)), torch.rand(1, 8).expand(batch, -1)
    with torch.no_grad():
        together = stacked.q_values(x, speed, steer, command, taus)  # (3, B, 27)
        for i in range(batch):
            alone = stacked.q_values(x[i : i + 1], speed[i : i + 1], steer[i : i + 1], command[i : i + 1], taus[:1])
            assert torch.equal(together[:, i : i + 1], alone), i


def test_each_sample_uses_its_own_commands_branch():
    torch.manual_seed(0)
    net = ConditionalIQN(actions=4, state_size=12, hidden=8, branch_hidden=6, embedding=4).eval()
    state, speed, steer, taus = torch.randn(3, 12), torch.rand(3, 4), torch.rand(3, 4), torch.rand(3, 5)
    mixed = net(state, speed, steer, torch.tensor([Command.LEFT, Command.RIGHT, Command.LEFT]), taus)  # (3, 5, 4)
    assert mixed.shape == (3, 5, 4)
    for c in (Command.LEFT, Command.RIGHT):  # the same rows through one branch only
        alone = net(state, speed, steer, torch.full((3,), int(c)), taus)
        rows = [0, 2] if c == Command.LEFT else [1]
        torch.testing.assert_close(mixed[rows], alone[rows])
    with torch.no_grad():  # changing the STRAIGHT branch leaves LEFT/RIGHT samples alone
        net.branches[Command.STRAIGHT][0].weight_mu.add_(1.0)
    torch.testing.assert_close(net(state, speed, steer, torch.tensor([1, 2, 1]), taus), mixed)


def test_quantile_huber_loss_by_hand():
    quantiles, taus = torch.tensor([[0.0, 1.0]]), torch.tensor([[0.25, 0.75]])
    # target 0.5: deltas +0.5, -0.5 -> huber 0.125 each, weights |0.25 - 0| and |0.75 - 1|: 0.0625
    # target 3.0: deltas 3, 2 -> huber 2.5, 1.5, weights 0.25, 0.75: 1.75; mean over the 2 targets
    loss = quantile_huber_loss(quantiles, taus, torch.tensor([[0.5, 3.0]]), kappa=1.0)
    torch.testing.assert_close(loss, torch.tensor([(0.0625 + 1.75) / 2]))


def test_the_iqn_loss_of_a_fixed_batch_by_hand():
    """iqn_loss on two transitions against the equations computed one term at a time in float64:
    the double-Q selection by the online net's mean over K, the n-step target from the target
    net, the chosen action's quantiles, the quantile Huber weights, sum over i, mean over j."""
    torch.manual_seed(0)
    online, target = (ConditionalIQN(3, 4, hidden=5, branch_hidden=4, embedding=3) for _ in range(2))
    for net, seed in ((online, 1), (target, 2)):
        net.reset_noise(torch.Generator().manual_seed(seed))
    batch = {
        "state": torch.randn(2, 4),
        "speed": torch.rand(2, 4),
        "steer": torch.rand(2, 4) - 0.5,
        "command": torch.tensor([0, 2]),
        "action": torch.tensor([2, 0]),
        "returns": torch.tensor([0.5, -1.0]),
        "discounts": torch.tensor([0.99**3, 0.0]),
        "next_state": torch.randn(2, 4),
        "next_speed": torch.rand(2, 4),
        "next_steer": torch.rand(2, 4) - 0.5,
        "next_command": torch.tensor([1, 2]),
    }
    n, n_target, k, kappa = 3, 2, 4, 1.0
    losses = iqn_loss(online, target, batch, n, n_target, k, kappa, torch.Generator().manual_seed(7))  # (2,)

    draws = torch.Generator().manual_seed(7)  # the same draws, in the loss's order: K, N', then N taus
    taus_k, taus_target, taus = (torch.rand(2, m, generator=draws) for m in (k, n_target, n))
    nxt = [batch[f"next_{key}"] for key in ("state", "speed", "steer", "command")]
    with torch.no_grad():
        z_select = online(*nxt, taus_k).double()  # (2, K, A)
        z_target = target(*nxt, taus_target).double()  # (2, N', A)
        z = online(batch["state"], batch["speed"], batch["steer"], batch["command"], taus).double()  # (2, N, A)
    for b in range(2):
        q = [sum(z_select[b, i, a].item() for i in range(k)) / k for a in range(3)]
        best = max(range(3), key=q.__getitem__)
        t = [
            batch["returns"][b].item() + batch["discounts"][b].item() * z_target[b, j, best].item()
            for j in range(n_target)
        ]
        total = 0.0
        for j in range(n_target):
            for i in range(n):
                delta = t[j] - z[b, i, batch["action"][b]].item()
                huber = 0.5 * delta**2 if abs(delta) <= kappa else kappa * (abs(delta) - 0.5 * kappa)
                total += abs(taus[b, i].item() - (delta < 0)) * huber / kappa
        assert losses[b].item() == pytest.approx(total / n_target, rel=1e-5)


def _filled_replay(spec: AgentSpec, rng: np.random.Generator, state_size: int = 16) -> PrioritizedReplay:
    replay = PrioritizedReplay(spec.memory, 1, state_size, n_step=spec.n_step, gamma=spec.gamma, seed=0)
    n = 200
    action = rng.integers(0, 36, n)
    action[[60, 140]] = -1  # two episode ends
    replay.add(
        0,
        0,
        {
            "state": rng.normal(size=(n, state_size)),
            "speed": rng.random((n, 4)),
            "steer": rng.random((n, 4)),
            "command": rng.integers(0, 6, n),
            "action": action,
            "reward": (action % 2).astype(float),
            "terminal": np.isin(np.arange(n), [60]),
        },
    )
    replay.set_priorities(0, np.arange(n - spec.n_step), np.ones(n - spec.n_step))
    return replay


def test_the_learner_fits_its_replay_and_refreshes_priorities():
    spec = dataclasses.replace(TINY, gamma=0.01, lr=1e-2)  # nearly no bootstrap: Z(s, a) must fit the reward, a % 2
    replay = _filled_replay(spec, np.random.default_rng(0))
    torch.manual_seed(0)
    learner = Learner(ConditionalIQN(36, 16, spec.hidden, spec.branch_hidden, spec.embedding), replay, spec, seed=0)
    before = learner.replay.tree.leaves.copy()
    losses = [learner.update(beta=0.4)["loss"] for _ in range(160)]
    assert np.mean(losses[-20:]) < 0.25 * np.mean(losses[:20])
    assert not np.allclose(before, learner.replay.tree.leaves)
    assert learner.updates == 160  # target synced every 64 / 4 = 16 updates
    assert torch.equal(learner.target.hidden.weight_mu, learner.online.hidden.weight_mu)


def test_replay_batches_become_tensors_with_integer_indices():
    batch = as_tensors(_filled_replay(TINY, np.random.default_rng(1)).sample(8, 0.4))
    assert batch["action"].dtype == torch.int64 and batch["returns"].dtype == torch.float32 and "slots" not in batch
    assert batch["state"].dtype == torch.float16  # as stored: the network's torso casts it


def test_bad_rl_configs_name_the_field():
    with pytest.raises(ConfigError, match="rl.learn_start"):
        AgentSpec.from_dict({"learn_start": 10, "batch_size": 32})
    with pytest.raises(ConfigError, match="apex.backend"):
        ApexSpec.from_dict({"backend": "mpi"})
    with pytest.raises(
        ConfigError, match="apex.synchronised: false .* needs backend ray; the process backend is synchronised"
    ):
        ApexSpec.from_dict({"backend": "process", "synchronised": False})
    with pytest.raises(ConfigError, match="apex.actor_threads: must be > 0"):
        ApexSpec.from_dict({"backend": "process", "actor_threads": 0})
    with pytest.raises(ConfigError, match="unknown field"):
        AgentSpec.from_dict({"learning_rate": 1e-3})
    with pytest.raises(ConfigError, match="rl.lr: expected a float, got 'fast'"):  # not a TypeError inside validate
        AgentSpec.from_dict({"lr": "fast"})
    with pytest.raises(ConfigError, match="rl.steps: expected an int, got 1.5"):
        AgentSpec.from_dict({"steps": 1.5})
    spec = AgentSpec.from_dict({"lr": 1, "steps": 4e4})  # as YAML and the command line may write them
    assert type(spec.lr) is float and type(spec.steps) is int and spec.steps == 40_000


@pytest.fixture(scope="module")
def encoder_path(tmp_path_factory):
    """A frozen random encoder at 64x64 (the paper's random baseline: never trained)."""
    path = tmp_path_factory.mktemp("encoder") / "checkpoint.pt"
    torch.manual_seed(0)
    save_model(path, AffordanceModel(64, EncoderVariant.preset("random")))
    return str(path)


def _config(encoder_path: str | None, steps: int, torso: str = "frozen", **apex) -> ActorConfig:
    env = EnvSpec.from_dict({"town": CROSS, "traffic": {"vehicles": 0, "pedestrians": 0}, "camera": {"resolution": 64}})
    apex = ApexSpec(**{"actors": 2, "local_buffer": 50, "sync_every": 50, **apex})
    return ActorConfig(
        env=env,
        encoder=encoder_path,
        actions=ActionSet.preset("steer9"),
        agent=dataclasses.replace(TINY, steps=steps),
        apex=apex,
        seed=3,
        torso=torso,
    )


def _run(config: ActorConfig, folder) -> list:
    logs = []
    train(config, folder, lambda metrics, step: logs.append((step, metrics)), progress_bar=False)
    return logs


def test_apex_inline_learns_from_what_its_actors_push_and_is_deterministic(encoder_path, tmp_path):
    config = _config(encoder_path, steps=400)
    first, second = _run(config, tmp_path / "a"), _run(config, tmp_path / "b")
    untimed = [
        [(step, {k: v for k, v in m.items() if not k.endswith("_per_s")}) for step, m in logs]
        for logs in (first, second)
    ]
    assert untimed[0] == untimed[1]  # same seed, same numbers
    steps = [s for s, _ in first]
    assert steps == list(range(50, 401, 50))
    last = first[-1][1]
    assert last["replay_size"] > 300 and "loss" in last and last["replay_bytes_per_transition"] > 8192 * 2
    assert sorted(p.name for p in (tmp_path / "a").glob("snapshot-*.pt")) == [
        "snapshot-000000000200.pt",
        "snapshot-000000000400.pt",
    ]


def test_the_process_backend_plays_beside_the_learner_and_is_deterministic(encoder_path, tmp_path):
    """Each actor in its own process, a round playing while the learner trains on the one
    before: the same numbers for the same seed, whatever the timing."""
    config = _config(encoder_path, steps=200, backend="process")
    first, second = _run(config, tmp_path / "a"), _run(config, tmp_path / "b")
    untimed = [
        [(step, {k: v for k, v in m.items() if not k.endswith("_per_s")}) for step, m in logs]
        for logs in (first, second)
    ]
    assert untimed[0] == untimed[1]
    assert [s for s, _ in first] == list(range(50, 201, 50))  # both actors' reports, 50 steps each
    assert "loss" in first[-1][1] and first[-1][1]["loop_updates_per_s"] > 0
    weights = [load_snapshot(folder / "snapshot-000000000200.pt")[0] for folder in (tmp_path / "a", tmp_path / "b")]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_closing_the_process_backend_lets_each_actor_play_out_its_round_and_exit(encoder_path):
    """The loop ends with a round in flight: each actor plays it out, its report is read and
    dropped, and it exits on its own after the None (exit code 0, not killed)."""
    config = _config(encoder_path, steps=100, backend="process", actors=1)
    backend = ProcessBackend(config, 0, [0] * config.apex.streams)
    weights = make_network(config).state_dict()
    assert len(backend.rounds(lambda: weights, lambda: True)) == 1  # round 0's report, round 1 started
    backend.close()
    assert [process.exitcode for process in backend.processes] == [0]


def test_a_process_actor_plays_each_round_with_the_weights_its_start_was_given(encoder_path):
    """The weights cross in shared memory, refilled between an actor's rounds: its rounds are
    an inline actor's given the same weights in the same order (call k returns round k, which
    started with call k - 1's weights; rounds 0 and 1 both with the first call's)."""
    config = _config(encoder_path, steps=100, backend="process", actors=1)

    def weights(seed: int) -> dict[str, torch.Tensor]:
        torch.manual_seed(seed)
        return make_network(config).state_dict()

    given = [weights(seed) for seed in (1, 2, 3)]
    backend = ProcessBackend(config, 0, [0] * config.apex.streams)
    try:
        played = [backend.rounds(lambda w=w: w, lambda: True)[0] for w in given]
    finally:
        backend.close()
    threads = torch.get_num_threads()
    torch.set_num_threads(config.apex.actor_threads)  # the worker's: the same sums
    try:
        inline = InlineBackend(config, 0, [0] * config.apex.streams)
        expected = [inline.rounds(lambda w=w: w, lambda: True)[0] for w in (given[0], given[0], given[1])]
    finally:
        torch.set_num_threads(threads)
    for report, wanted in zip(played, expected):
        assert report.steps == wanted.steps and report.mean_q == wanted.mean_q
        assert len(report.chunks) == len(wanted.chunks) > 0
        for chunk, other in zip(report.chunks, wanted.chunks):
            assert (chunk.stream, chunk.first_step) == (other.stream, other.first_step)
            assert np.array_equal(chunk.steps, other.steps) and np.array_equal(chunk.losses, other.losses)
            assert all(np.array_equal(chunk.entries[k], other.entries[k]) for k in other.entries)


def test_a_run_this_machines_memory_cannot_hold_is_refused_naming_the_field(encoder_path):
    config = _config(encoder_path, steps=100, backend="process")
    config.check_memory(physical=8 * 2**30)  # fits
    with pytest.raises(ConfigError, match=r"apex.envs_per_actor: 2 actor\(s\) x 4096 envs need ~"):
        dataclasses.replace(config, apex=dataclasses.replace(config.apex, envs_per_actor=4096)).check_memory(
            physical=8 * 2**30
        )
    with pytest.raises(
        ConfigError,
        match="rl.memory: a replay of 10,000,000 transitions of 16,448 bytes needs 153.2 GiB; this machine has 8.0 GiB",
    ):
        dataclasses.replace(config, agent=dataclasses.replace(config.agent, memory=10_000_000)).check_memory(
            physical=8 * 2**30
        )


def test_an_actor_process_that_fails_is_an_error_with_its_traceback(encoder_path, tmp_path):
    config = _config(encoder_path, steps=100, backend="process")
    config = dataclasses.replace(config, encoder=str(tmp_path / "missing.pt"))
    with pytest.raises(RuntimeError, match="(?s)actor 0 failed.*missing.pt: no such encoder checkpoint"):
        _run(config, tmp_path / "run")


def test_a_device_or_runtime_this_machine_lacks_is_a_config_error(monkeypatch):
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="rl.device: 'cuda', but torch sees no CUDA GPU"):
            AgentSpec.from_dict({"device": "cuda"})
    assert AgentSpec.from_dict({"device": "auto"}).torch_device == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match="rl.encoder_runtime: must be one of"):
        AgentSpec.from_dict({"encoder_runtime": "tensorrt"})
    monkeypatch.setattr("ia_bench.affordance.runtime.openvino_installed", lambda: False)
    with pytest.raises(
        ConfigError, match=r"rl.encoder_runtime: 'openvino' needs OpenVINO, which is not installed: pip install"
    ):
        AgentSpec.from_dict({"encoder_runtime": "openvino"})
    assert (
        AgentSpec.from_dict({"encoder_runtime": "auto"}).encoder_runtime == "auto"
    )  # resolved where it runs: torch here


# reads the clock every 10 ms for 2.5 s of wall time, then prints the wall and the running seconds
STOPPED_CHILD = """
import time
from ia_bench.clock import RunClock
clock = RunClock()
with clock.counting():
    print("ready", flush=True)
    while time.perf_counter() - clock.began < 2.5:
        running = clock.seconds()
        time.sleep(0.01)
print(time.perf_counter() - clock.began, running, flush=True)
"""


def test_the_loop_clock_leaves_out_the_time_its_process_stood_stopped():
    child = subprocess.Popen([sys.executable, "-c", STOPPED_CHILD], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline() == "ready\n"
    time.sleep(0.3)
    stopped_at = time.perf_counter()
    child.send_signal(signal.SIGSTOP)
    time.sleep(1.0)
    child.send_signal(signal.SIGCONT)
    stopped = time.perf_counter() - stopped_at
    wall, running = map(float, child.stdout.readline().split())
    assert child.wait(timeout=30) == 0
    assert stopped - 0.05 <= wall - running <= stopped + 0.5  # the pause, and at most a reading's gap more


def test_a_killed_run_resumes_from_its_checkpoint(encoder_path, tmp_path, capsys):
    _run(_config(encoder_path, steps=200), tmp_path)  # "killed" after its checkpoint at 200
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    logs = _run(_config(encoder_path, steps=400), tmp_path)
    assert logs[0][0] == 250  # continues after step 200
    resumed = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["progress"]
    assert resumed.resumes == 1 and resumed.actor_steps == 400 and resumed.snapshots == [200, 400]
    assert resumed.learning_began > 200  # the replay was not saved: it refilled before learning again
    assert (
        torch.load(tmp_path / "checkpoint.pt", weights_only=False)["learner"]["updates"] > state["learner"]["updates"]
    )
    # the wall time summed over the two segments, the snapshots' their own
    first, second = (snapshot_wall_s(tmp_path / f"snapshot-{s:012d}.pt") for s in (200, 400))
    assert 0 < first <= state["progress"].wall_s < second <= resumed.wall_s
    old = torch.load(tmp_path / "checkpoint.pt", weights_only=False)  # as a run begun before wall time was kept
    del vars(old["progress"])["wall_s"]
    sealed.save_torch(old, tmp_path / "checkpoint.pt")
    _run(_config(encoder_path, steps=600), tmp_path)
    assert snapshot_wall_s(tmp_path / "snapshot-000000000600.pt") is None  # unknown, not counted from the resume
    (tmp_path / "snapshot-000000000200.pt").unlink()  # a gap: the learning check's bag at 400 refuses before driving
    with pytest.raises(SystemExit):
        check_main([str(tmp_path), "--bagging", "q_mean"])
    assert "needs the snapshots near steps [200]" in capsys.readouterr().err


def test_a_run_resumed_with_its_replay_learns_on_without_refilling_it(encoder_path, tmp_path):
    def config(steps: int) -> ActorConfig:
        plain = _config(encoder_path, steps=steps)
        return dataclasses.replace(plain, agent=dataclasses.replace(plain.agent, checkpoint_replay=True))

    _run(config(200), tmp_path)  # "killed" after its checkpoint at 200
    before = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    logs = _run(config(400), tmp_path)
    resumed = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["progress"]
    assert resumed.resumes == 1 and resumed.learning_began == before["progress"].learning_began < 200
    assert logs[0][0] == 250 and logs[0][1]["replay_size"] > 200  # the saved transitions, and the new round's
    assert "loss" in logs[0][1]  # learning from the first round on


def test_a_checkpoints_replay_is_saved_as_tensors_and_one_saved_as_arrays_restores_the_same(encoder_path, tmp_path):
    plain = _config(encoder_path, steps=200)
    config = dataclasses.replace(plain, agent=dataclasses.replace(plain.agent, checkpoint_replay=True))
    _run(config, tmp_path)
    saved = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert all(isinstance(v, torch.Tensor) for k, v in saved["replay"].items() if k != "rng")

    def restored() -> PrioritizedReplay:
        agent = config.agent
        replay = PrioritizedReplay(
            agent.memory, config.apex.streams, config.state_shape, config.state_dtype, n_step=agent.n_step
        )
        Checkpoint(tmp_path, config).restore(Learner(make_network(config), replay, agent, config.seed), replay)
        return replay

    new = restored()
    saved["replay"] = {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in saved["replay"].items()}
    sealed.save_torch(saved, tmp_path / "checkpoint.pt")  # as runs before wrote it
    old = restored()
    assert len(new) == len(old) > 0
    for name, array in {**new.storage, "tree": new.tree.tree, "written": new.written}.items():
        assert np.array_equal(array, saved["replay"][name])
        assert np.array_equal(array, {**old.storage, "tree": old.tree.tree, "written": old.written}[name])


def test_a_cache_copied_elsewhere_reads_its_own_encoder(encoder_path, tmp_path):
    root = tmp_path / "cache"
    encoder = root / "encoder" / "e0" / "checkpoint.pt"
    encoder.parent.mkdir(parents=True)
    for path in (Path(encoder_path), sealed.record(Path(encoder_path))):
        shutil.copy(path, encoder.parent / path.name)
    agent = root / "agent" / "a0"
    _run(_config(str(encoder), steps=200), agent)
    assert (
        json.loads((agent / "config.json").read_text())["encoder"] == "encoder/e0/checkpoint.pt"
    )  # by key, in the cache
    moved = tmp_path / "mounted"
    shutil.move(root, moved)  # the original is gone: only the copy's encoder can be read
    assert load_config(moved / "agent" / "a0").encoder == str((moved / "encoder" / "e0" / "checkpoint.pt").resolve())
    assert drive(moved / "agent" / "a0", 200, episodes=1, max_steps=10)[0].steps > 0


def test_a_snapshot_of_another_action_set_is_refused(encoder_path, tmp_path, capsys):
    config = _config(encoder_path, steps=200)
    _run(config, tmp_path)
    assert load_config(tmp_path) == config  # the learning check reads the run's config back
    greedy = drive(tmp_path, 200, episodes=2, max_steps=30)
    metres = [r.distance_m for r in greedy]
    assert (
        len(metres) == 2
        and all(d >= 0 for d in metres)
        and metres == [r.distance_m for r in drive(tmp_path, 200, 2, 30)]
    )
    assert all(r.steps <= 30 and r.reason for r in greedy)  # each ends by a termination or at max_steps ("duration")
    other = dataclasses.replace(config, actions=ActionSet.preset("steer27"))
    with pytest.raises(ConfigError, match="snapshot of another network"):
        load_snapshot(tmp_path / "snapshot-000000000200.pt", other)
    with pytest.raises(SystemExit):  # the learning check names the snapshots there are
        check_main([str(tmp_path), "--snapshots", "300"])
    assert "no snapshot at step(s) [300] (it has [200])" in capsys.readouterr().err
    check_main([str(tmp_path), "--episodes", "2", "--max-steps", "30", "--seed", "0"])  # the episodes above
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [row[0] for row in rows] == ["random", "200"] and float(rows[1][1]) == pytest.approx(
        np.mean(metres), abs=0.05
    )
    assert all("ended:" in row for row in rows)  # each row says how its episodes ended
    check_main(
        [
            str(tmp_path),
            "--episodes",
            "2",
            "--max-steps",
            "30",
            "--seed",
            "0",
            "--snapshots",
            "200",
            "--bagging",
            "q_mean",
        ]
    )
    header, _, bagged = capsys.readouterr().out.splitlines()
    assert (
        header.endswith("bagging q_mean") and bagged.split()[1] == rows[1][1]
    )  # the first bag holds one snapshot: itself
    with pytest.raises(ConfigError, match="checkpoint of another network"):
        _run(other, tmp_path)


@pytest.mark.slow  # Ray's start and its workers' imports: ~1-2 minutes on 2 cores
def test_the_ray_backend_runs_the_same_actors_in_ray_workers(encoder_path, tmp_path):
    ray = pytest.importorskip("ray")
    config = _config(encoder_path, steps=200, backend="ray")
    try:
        logs = _run(config, tmp_path)
    finally:
        ray.shutdown()
    assert sum(1 for _ in logs) == 4 and logs[-1][0] == 200  # 4 rounds of 50 steps from 2 actors
    assert logs[-1][1]["replay_size"] > 100 and (tmp_path / "snapshot-000000000200.pt").is_file()


def test_more_actors_than_ray_can_start_is_a_clear_error(encoder_path, tmp_path):
    ray = pytest.importorskip("ray")
    try:
        with pytest.raises(ConfigError, match="apex.actors: 64 actors, but the Ray cluster has"):
            _run(_config(encoder_path, steps=100, backend="ray", actors=64), tmp_path)
    finally:
        ray.shutdown()


def test_a_pixel_baseline_trains_its_torso_by_rl_from_an_image_replay(tmp_path):
    """Figure 7's DQN at 84x84: no encoder, the replay holds the grayscale frames, and the
    learner's updates change the convolutions (the frozen encoder's never change)."""
    config = _config(None, steps=200, torso="dqn84")
    torch.manual_seed(config.seed)  # train() builds its network after this seed: the same initial weights
    initial = make_network(config).torso.state_dict()
    logs = _run(config, tmp_path)
    assert logs[-1][1]["replay_bytes_per_transition"] > 4 * 84 * 84 and "loss" in logs[-1][1]
    trained, _ = load_snapshot(tmp_path / "snapshot-000000000200.pt", config)
    changed = [k for k, v in initial.items() if not torch.equal(trained[f"torso.{k}"], v)]
    assert changed and all(k.startswith("convs.") for k in changed)
    assert drive(tmp_path, 200, episodes=1, max_steps=20)[0].distance_m >= 0


def test_the_explicit_oracle_learns_from_the_envs_ground_truth_affordances(tmp_path):
    """encoder=explicit: no encoder, the replay holds the 9 affordances (fp32) the env puts in
    its observations, and the greedy agent drives from them."""
    config = _config(None, steps=200, torso="explicit")
    config = dataclasses.replace(config, env=dataclasses.replace(config.env, affordance_state=True))
    logs = _run(config, tmp_path)
    assert "loss" in logs[-1][1] and logs[-1][1]["replay_bytes_per_transition"] < 200
    assert drive(tmp_path, 200, episodes=1, max_steps=20)[0].distance_m >= 0


def test_an_agent_on_projected_features_learns_and_drives_its_bag(encoder_path, tmp_path):
    """rl.state_projection: the replay holds the frozen features, the network projects them; its
    snapshots load into the bagged greedy policy, which stacks their projections."""
    config = _config(encoder_path, steps=200)
    config = dataclasses.replace(config, agent=dataclasses.replace(config.agent, state_projection=32))
    logs = _run(config, tmp_path)
    assert "loss" in logs[-1][1] and logs[-1][1]["replay_bytes_per_transition"] > 8192 * 2
    assert load_snapshot(tmp_path / "snapshot-000000000200.pt", config)[0]["torso.project.weight"].shape == (32, 8192)
    assert drive(tmp_path, 200, episodes=1, max_steps=20)[0].distance_m >= 0


def test_the_predicted_torso_learns_from_the_encoders_heads(encoder_path, tmp_path):
    """encoder=predicted: the actors run the encoder and its FC heads, the replay holds their 9
    affordances (fp32), and the greedy agent drives from them."""
    logs = _run(_config(encoder_path, steps=200, torso="predicted"), tmp_path)
    assert "loss" in logs[-1][1] and logs[-1][1]["replay_bytes_per_transition"] < 200
    assert drive(tmp_path, 200, episodes=1, max_steps=20)[0].distance_m >= 0


def test_an_actor_config_pairs_the_frozen_torso_with_an_encoder(encoder_path):
    with pytest.raises(ConfigError, match="encoder.rl_torso"):
        _config(None, steps=100).validate()
    with pytest.raises(ConfigError, match="encoder.rl_torso"):
        _config(encoder_path, steps=100, torso="dqn").validate()


@pytest.mark.parametrize("rectified", [True, False])
def test_fused_radam_clips_the_gradients_norm_as_clip_grad_norm_does(rectified):
    """The clip in the kernel's pass: torch's clip_grad_norm_ then torch's RAdam (or Adam, with
    ``rectified=False``), within float32 rounding, on steps whose gradient norm is above the
    limit and steps below it, through RAdam's momentum-only first steps."""
    torch.manual_seed(0)
    ours = [torch.nn.Parameter(torch.randn(50, 30)), torch.nn.Parameter(torch.randn(30))]
    theirs = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    fused = FusedRAdam(ours, lr=1e-2, eps=3e-4, max_grad_norm=30.0, rectified=rectified)
    kind = torch.optim.RAdam if rectified else torch.optim.Adam
    reference = kind(theirs, lr=1e-2, eps=3e-4, foreach=True)
    generator, clipped = torch.Generator().manual_seed(1), 0
    for step in range(20):
        size = 0.4 if step % 2 else 1.5  # a norm of ~16 or ~59 against the limit of 30
        for a, b in zip(ours, theirs):
            a.grad = size * torch.randn(a.shape, generator=generator)
            b.grad = a.grad.clone()
        clipped += float(torch.nn.utils.clip_grad_norm_(theirs, 30.0)) > 30.0
        fused.step()
        reference.step()
        for a, b in zip(ours, theirs):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert clipped == 10


def test_fused_radam_takes_torch_radams_steps_and_state():
    """The learner's RAdam on the fused Adam kernel: the same parameters as torch's RAdam within
    float32 rounding, through the momentum-only first steps and a parameter that skips steps
    (a branch no sample used), and a state torch's RAdam loads."""
    torch.manual_seed(0)
    ours = [
        torch.nn.Parameter(torch.randn(50, 30)),
        torch.nn.Parameter(torch.randn(30)),
        torch.nn.Parameter(torch.randn(7, 3)),
    ]
    theirs = [torch.nn.Parameter(p.detach().clone()) for p in ours]
    fused, reference = FusedRAdam(ours, lr=1e-2, eps=3e-4), torch.optim.RAdam(theirs, lr=1e-2, eps=3e-4, foreach=True)
    generator = torch.Generator().manual_seed(1)
    for step in range(40):
        for i, (a, b) in enumerate(zip(ours, theirs)):
            grad = None if i == 2 and step % 3 == 0 else torch.randn(a.shape, generator=generator)
            a.grad, b.grad = grad, None if grad is None else grad.clone()
        fused.step()
        reference.step()
        for a, b in zip(ours, theirs):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert fused.state[ours[2]]["step"] == reference.state[theirs[2]]["step"] == 26  # its 14 skipped steps
    reference.load_state_dict(fused.state_dict())
