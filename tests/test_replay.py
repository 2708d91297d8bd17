"""The feature replay: sum tree, n-step transitions across episode ends, Ape-X streams and their
ring, IS weights, resume."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from ia_bench.rl.replay import LOSS_EPSILON, PrioritizedReplay, SumTree, n_step_targets

# One stream's entries, n = 3, gamma = 0.5: a real termination at 2, a time-limit truncation at 5.
ACTIONS = np.array([1, 2, -1, 0, 0, -1, 1, 1, 0, 0])
REWARDS = np.array([1, 2, 0, 4, 8, 0, 16, 32, 64, 128], np.float32)
TERMINALS = np.array([0, 0, 1, 0, 0, 0, 0, 0, 0, 0], bool)
# By hand: (return, discount, offset) of each complete transition.
EXPECTED = {
    0: (1 + 0.5 * 2, 0.0, 2),
    1: (2, 0.0, 1),
    3: (4 + 0.5 * 8, 0.25, 2),
    4: (8, 0.5, 1),
    6: (16 + 0.5 * 32 + 0.25 * 64, 0.125, 3),
}


def entries(
    actions, rewards=None, terminals=None, first_id: int = 0, state_shape: int = 3, history: int = 4
) -> dict[str, np.ndarray]:
    """A chunk whose every field encodes the entry's id, so a sampled entry can be told apart."""
    ids = first_id + np.arange(len(actions))  # (L,)
    return {
        "state": np.repeat(ids[:, None], state_shape, 1).astype(np.float32),
        "speed": np.tile(ids[:, None], (1, history)) + 0.5,
        "steer": -np.tile(ids[:, None], (1, history)),
        "command": ids % 6,
        "action": np.asarray(actions),
        "reward": np.zeros(len(actions)) if rewards is None else rewards,
        "terminal": np.zeros(len(actions), bool) if terminals is None else terminals,
    }


def test_sum_tree_total_and_last_write_wins():
    tree = SumTree(5)  # not a power of two: padding leaves
    tree.update(np.arange(5), [1, 2, 3, 4, 5])
    assert tree.total == 15 and len(tree.leaves) == 5 and tree.count == 5
    tree.update(np.array([2, 4, 2, 4]), [10, 7, 0.5, 0])
    assert np.array_equal(tree.leaves, [1, 2, 0.5, 4, 0]) and tree.total == 7.5 and tree.count == 4
    inner = np.arange(1, tree.size)
    assert np.array_equal(tree.tree[inner], tree.tree[2 * inner] + tree.tree[2 * inner + 1])
    with pytest.raises(ValueError, match="finite"):
        tree.update([0], [np.nan])


def test_sum_tree_samples_in_proportion_to_priority():
    tree = SumTree(5)
    tree.update(np.arange(5), [1, 2, 0, 3, 4])
    found = tree.find(np.random.default_rng(0).uniform(0, tree.total, 40_000))
    frequencies = np.bincount(found, minlength=5) / len(found)
    assert np.all(np.abs(frequencies - np.array([1, 2, 0, 3, 4]) / 10) < 0.01) and frequencies[2] == 0
    assert list(tree.find([0.0, 2.999, 3.0, tree.total])) == [0, 1, 3, 4]  # interval edges; never the zero leaf


def test_n_step_targets_stop_at_termination_and_truncation():
    returns, discounts, offsets, complete = n_step_targets(REWARDS, ACTIONS, TERMINALS, 3, 0.5)
    assert list(np.flatnonzero(complete)) == sorted(EXPECTED)  # not the final observations 2, 5; 7..9 look past the end
    for t, (expected_return, expected_discount, offset) in EXPECTED.items():
        assert (returns[t], discounts[t], offsets[t]) == (expected_return, expected_discount, offset)
    assert not np.any(returns[~complete]) and not np.any(discounts[~complete]) and not np.any(offsets[~complete])


def test_sampled_transitions_are_the_hand_computed_ones_and_never_incomplete():
    replay = PrioritizedReplay(20, streams=2, state_shape=3, n_step=3, gamma=0.5)
    with pytest.raises(ValueError, match="nothing to sample"):
        replay.sample(4, beta=0.4)
    replay.add(0, 0, entries([0, 0, 0, 0], first_id=100))  # another actor's segment, without priorities
    replay.add(1, 0, entries(ACTIONS, REWARDS, TERMINALS))
    replay.set_priorities(1, np.arange(10), np.ones(10))
    assert len(replay) == len(EXPECTED)  # final observations and transitions 7..9 (look-ahead not arrived) stay at 0
    batch = replay.sample(200, beta=0.4)
    ids = batch["state"][:, 0].astype(int)  # (B,)
    assert set(ids) == set(EXPECTED) and np.all(batch["slots"] == 10 + ids)
    assert np.array_equal(batch["returns"], [EXPECTED[t][0] for t in ids])
    assert np.array_equal(batch["discounts"], [EXPECTED[t][1] for t in ids])
    following = ids + np.array([EXPECTED[t][2] for t in ids])  # (B,)
    assert np.array_equal(batch["next_state"], np.repeat(following[:, None], 3, 1))
    assert np.array_equal(batch["next_speed"][:, 0], following + 0.5) and np.array_equal(
        batch["next_steer"][:, 0], -following
    )
    assert np.array_equal(batch["next_command"], following % 6) and np.array_equal(batch["action"], ACTIONS[ids])
    assert (
        batch["state"].dtype == np.float16 and batch["returns"].dtype == batch["weights"].dtype == np.float32
    )  # the state as stored
    assert batch["command"].dtype == batch["action"].dtype == batch["slots"].dtype == np.int64


def test_the_ring_wraps_destroying_old_transitions_and_none_crosses_the_wrap_point():
    replay = PrioritizedReplay(20, streams=2, state_shape=3, n_step=3, gamma=0.5)
    replay.add(1, 0, entries(ACTIONS, REWARDS, TERMINALS))
    replay.set_priorities(1, np.arange(10), np.ones(10))
    replay.add(1, 10, entries([0, 0, 0, 0], first_id=10))  # steps 10..13 overwrite the slots of steps 0..3
    replay.set_priorities(1, np.arange(2, 14), np.ones(12))  # 7, 8, 9 would cross the wrap point; 2, 3 are gone
    assert len(replay) == 3 and set(replay.sample(100, beta=0.4)["state"][:, 0].astype(int)) == {4, 6, 10}
    replay.set_priorities(1, [0, 1], [1, 1])  # overwritten: silently skipped
    assert len(replay) == 3
    with pytest.raises(ValueError, match="not written yet"):
        replay.set_priorities(1, [14], [1])


def test_add_refuses_out_of_order_chunks_and_too_small_segments():
    replay = PrioritizedReplay(20, streams=2, state_shape=3)
    replay.add(0, 0, entries([0, 0, 0]))
    for stream, first_step in ((0, 4), (0, 0), (1, 3)):
        with pytest.raises(ValueError, match="expected"):
            replay.add(stream, first_step, entries([0]))
    with pytest.raises(ValueError, match="too few"):
        PrioritizedReplay(8, streams=2, state_shape=3, n_step=3)


def test_importance_weights_and_priority_exponent():
    replay = PrioritizedReplay(10, streams=1, state_shape=3, n_step=1, priority_exponent=1.0)
    replay.add(0, 0, entries([0, 0, 0, -1]))
    replay.set_priorities(0, [0, 1, 2], [2, 2, 2])
    assert np.array_equal(replay.sample(9, beta=0.7)["weights"], np.ones(9))
    replay.set_priorities(0, [0, 1], [1, 4])
    replay.set_priorities(0, [2], [0])  # a zero loss stays sampleable
    batch = replay.sample(50, beta=0.5)
    assert replay.tree.leaves[2] == LOSS_EPSILON and set(batch["slots"]) == {0, 1}
    assert np.allclose(batch["weights"][batch["slots"] == 0], 1.0) and np.allclose(
        batch["weights"][batch["slots"] == 1], 4**-0.5
    )
    paper = PrioritizedReplay(10, streams=1, state_shape=3, n_step=1)
    paper.add(0, 0, entries([0, -1]))
    paper.set_priorities(0, [0], [32.0])
    assert paper.tree.leaves[0] == pytest.approx(2.0)  # 32 ** 0.2


def test_learner_updates_priorities_but_never_revives_an_overwritten_slot():
    replay = PrioritizedReplay(6, streams=1, state_shape=3, n_step=1)
    replay.add(0, 0, entries([0, 0, 0, 0, 0, 0]))
    replay.set_priorities(0, np.arange(5), np.ones(5))
    batch = replay.sample(10, beta=0.4)
    replay.add(0, 6, entries([0, 0], first_id=6))  # an actor overwrites slots 0 and 1 while the learner trains
    replay.update_priorities(batch["slots"], np.full(10, 32.0))
    assert (
        replay.tree.leaves[0] == replay.tree.leaves[1] == 0
        and np.allclose(replay.tree.leaves[2:5], 2.0)
        and len(replay) == 3
    )


def test_features_are_stored_in_half_precision():
    replay = PrioritizedReplay(10, streams=1, state_shape=8192)
    chunk = entries([0, 0, 0, 0, 0, -1], state_shape=8192)
    chunk["state"] = np.full((6, 8192), 0.1, np.float32)
    replay.add(0, 0, chunk)
    replay.set_priorities(0, [0, 1, 2], [1, 1, 1])
    assert replay.storage["state"].dtype == np.float16
    assert np.all(replay.sample(4, beta=0.4)["state"] == np.float32(np.float16(0.1)))
    assert (
        replay.nbytes_per_transition
        == 8192 * 2 + 2 * 4 * 4 + 1 + 2 + 4 + 1
        == sum(a.nbytes for a in replay.storage.values()) // 10
    )
    assert replay.nbytes_per_transition * 60 < 4 * 288 * 288 * 3  # the pixel replay it replaces


def test_a_restored_replay_samples_as_the_original():
    rng = np.random.default_rng(1)
    original = PrioritizedReplay(40, streams=2, state_shape=5, seed=3)
    for stream, first_step, length in ((0, 0, 15), (1, 0, 12), (0, 15, 10)):  # stream 0 wraps its 20 slots
        chunk = entries(rng.integers(-1, 4, length), rng.normal(size=length), rng.random(length) < 0.5, state_shape=5)
        chunk["state"] = rng.normal(size=(length, 5))
        original.add(stream, first_step, chunk)
        original.set_priorities(stream, first_step + np.arange(length), rng.exponential(size=length))
    original.sample(8, beta=0.4)  # move the generator off its seed
    restored = PrioritizedReplay(40, streams=2, state_shape=5, seed=99)
    restored.load_state_dict(pickle.loads(pickle.dumps(original.state_dict())))
    assert len(restored) == len(original)
    for _ in range(3):
        a, b = original.sample(16, beta=0.6), restored.sample(16, beta=0.6)
        assert all(np.array_equal(a[key], b[key]) for key in a)
    with pytest.raises(ValueError, match="shape"):
        PrioritizedReplay(40, streams=2, state_shape=4).load_state_dict(original.state_dict())
