"""Prioritised n-step replay of RL states, laid out as Ape-X actor streams.

With implicit affordances the state is the frozen encoder's features, never images: at paper scale
one entry is 8192 float16 features (16 KiB) where a pixel replay would hold a 4 x 288 x 288 x 3 uint8
stack (972 KiB), which is what lets a million-transition replay fit in memory. The Figure 7
baselines, trained by RL from pixels, do store the stacks (``ia_bench.rl.inputs``).

Each actor owns a contiguous ring segment and writes its entries in time order, so an n-step
transition is read straight from consecutive slots at sample time and nothing but the entries is
stored. A transition only becomes sampleable when the actor gives it a priority, which it can only do
once the n-step look-ahead has arrived; until then (and as soon as its slot is overwritten) its
priority is 0, so no stale or half-known transition is ever sampled.
"""

from __future__ import annotations

import numpy as np

LOSS_EPSILON = 1e-6  # losses are clipped to this before the exponent, so a zero-loss transition stays sampleable


class SumTree:
    """Binary sum tree: proportional sampling and priority updates in O(log capacity), vectorised over a batch.

    Node 1 is the root and node i has children 2i and 2i + 1; leaf j is node ``size + j``, ``size`` being
    the smallest power of two >= capacity. The padding leaves stay 0, so they are never found.
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.depth = (capacity - 1).bit_length()
        self.size = 1 << self.depth
        self.tree = np.zeros(2 * self.size)  # (2 size,) float64 node sums; node 0 unused
        self.count = 0  # leaves with a priority > 0, kept up to date so that len() is O(1)

    @property
    def total(self) -> float:
        return float(self.tree[1])

    @property
    def leaves(self) -> np.ndarray:
        """(capacity,) float64 view of the leaf priorities."""
        return self.tree[self.size : self.size + self.capacity]

    def update(self, indices: np.ndarray, priorities: np.ndarray | float) -> None:
        """Set leaves indices (k,) to priorities (k,) (or one scalar); for a repeated index the last write wins."""
        indices = np.asarray(indices, np.int64)  # (k,)
        priorities = np.broadcast_to(np.asarray(priorities, np.float64), indices.shape)  # (k,)
        if indices.size and not 0 <= indices.min() <= indices.max() < self.capacity:
            raise IndexError(f"leaf indices must lie in [0, {self.capacity})")
        if not np.all(np.isfinite(priorities) & (priorities >= 0)):
            raise ValueError("priorities must be finite and >= 0 (a NaN would poison every sum above it)")
        last = len(indices) - 1 - np.unique(indices[::-1], return_index=True)[1]  # (u,) each index's last write
        nodes = indices[last] + self.size  # (u,)
        self.count += int(np.count_nonzero(priorities[last]) - np.count_nonzero(self.tree[nodes]))
        self.tree[nodes] = priorities[last]
        for _ in range(self.depth):
            nodes = nodes // 2  # (u,) repeated parents get the same sum from the same children: harmless
            self.tree[nodes] = self.tree[2 * nodes] + self.tree[2 * nodes + 1]

    def find(self, values: np.ndarray) -> np.ndarray:
        """values (k,) in [0, total) -> the leaves (k,) whose prefix-sum interval holds each value.

        A branch is only taken if its sum is > 0, so rounding at an interval's edge (or a value at
        ``total``) can never land on a zero-priority leaf.
        """
        values = np.array(values, np.float64)  # (k,) a copy: consumed on the way down
        nodes = np.ones(len(values), np.int64)  # (k,)
        for _ in range(self.depth):
            left = self.tree[2 * nodes]  # (k,)
            right = (values >= left) & (self.tree[2 * nodes + 1] > 0)  # (k,)
            values -= np.where(right, left, 0.0)
            nodes = 2 * nodes + right
        return nodes - self.size

    def load(self, tree: np.ndarray) -> None:
        _copy_into(self.tree, tree, "tree")
        self.count = int(np.count_nonzero(self.leaves))


def n_step_targets(
    reward: np.ndarray, action: np.ndarray, terminal: np.ndarray, n: int, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The n-step transitions of one contiguous, time-ordered sequence of entries (T,).

    Returns returns (T,) float64, discounts (T,) float64, offsets (T,) int64 (the bootstrap entry is
    t + offset) and complete (T,) bool: False for final observations (action -1) and for transitions
    whose look-ahead runs past the end of the sequence; the other three are 0 there.
    """
    window = np.arange(len(action))[:, None] + np.arange(n + 1)  # (T, n+1) entry t + j
    known = window < len(action)  # (T, n+1)
    window = np.minimum(window, len(action) - 1)
    return _lookahead(
        np.asarray(reward)[window], np.asarray(action)[window], np.asarray(terminal)[window], known, n, gamma
    )


def _lookahead(
    reward: np.ndarray, action: np.ndarray, terminal: np.ndarray, known: np.ndarray, n: int, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """n-step quantities from look-ahead windows (k, n+1), where column j is entry t + j and ``known`` says
    whether that entry has arrived (the other columns may hold anything); the return values as n_step_targets."""
    final = known[:, 1:] & (action[:, 1:] == -1)  # (k, n) a final observation j + 1 entries ahead
    offsets = np.where(final.any(1), final.argmax(1) + 1, n)  # (k,) n_eff: cut at the episode's end
    ahead = np.arange(n + 1)  # (n+1,)
    # (k,) every entry read has arrived
    complete = (action[:, 0] != -1) & np.all(known | (ahead > offsets[:, None]), axis=1)
    returns = np.where(ahead[:n] < offsets[:, None], reward[:, :n], 0.0) @ gamma ** ahead[:n]  # (k,)
    discounts = gamma**offsets * ~terminal[np.arange(len(offsets)), offsets]  # (k,) no bootstrap after a termination
    return (
        np.where(complete, returns, 0.0),
        np.where(complete, discounts, 0.0),
        np.where(complete, offsets, 0),
        complete,
    )


def transitions(
    entries: dict[str, np.ndarray], index: np.ndarray, following: np.ndarray, returns: np.ndarray, discounts: np.ndarray
) -> dict[str, np.ndarray]:
    """The learning batch of the transitions starting at entries ``index`` (k,) and bootstrapping
    from ``following`` (k,): what the learner's loss and an actor's initial priorities read."""
    return {
        "state": entries["state"][index],  # (k, *state_shape) as stored: the torso casts it
        "speed": entries["speed"][index],  # (k, history)
        "steer": entries["steer"][index],  # (k, history)
        "command": entries["command"][index].astype(np.int64),  # (k,)
        "action": entries["action"][index].astype(np.int64),  # (k,)
        "returns": np.asarray(returns, np.float32),  # (k,)
        "discounts": np.asarray(discounts, np.float32),  # (k,)
        "next_state": entries["state"][following],  # (k, *state_shape)
        "next_speed": entries["speed"][following],  # (k, history)
        "next_steer": entries["steer"][following],  # (k, history)
        "next_command": entries["command"][following].astype(np.int64),  # (k,)
    }


def _copy_into(target: np.ndarray, source: np.ndarray, name: str) -> None:
    """Copy a saved array in place, refusing a shape that would merely broadcast."""
    if np.shape(source) != target.shape:
        raise ValueError(f"state_dict[{name!r}] has shape {np.shape(source)}, this replay needs {target.shape}")
    target[...] = source


class PrioritizedReplay:
    """Proportional prioritised replay (Schaul et al. 2016) of n-step transitions, one ring segment per actor stream.

    Stream s owns slots [s * segment, (s + 1) * segment), segment = capacity // streams; its entry number
    ``step`` (its own counter from 0) lives at slot ``s * segment + step % segment``. A transition is never
    built across the segment's wrap point, so the few that would cross it are never sampleable.
    """

    def __init__(
        self,
        capacity: int,
        streams: int,
        state_shape: int | tuple[int, ...],
        state_dtype=np.float16,
        history: int = 4,
        n_step: int = 3,
        gamma: float = 0.99,
        priority_exponent: float = 0.2,
        seed: int = 0,
    ):
        self.segment = capacity // streams
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if self.segment <= n_step + 1:
            raise ValueError(
                f"capacity // streams = {self.segment} slots per stream is too few for {n_step}-step transitions "
                f"(need more than {n_step + 1})"
            )
        self.streams, self.n_step, self.gamma, self.priority_exponent = streams, n_step, gamma, priority_exponent
        self.capacity = self.segment * streams  # the remainder of capacity // streams is left unused
        self.storage = {
            "state": np.zeros(
                (self.capacity, *np.atleast_1d(state_shape)), state_dtype
            ),  # (S, *state_shape) features in half precision, or pixels
            "speed": np.zeros((self.capacity, history), np.float32),  # (S, history)
            "steer": np.zeros((self.capacity, history), np.float32),  # (S, history)
            "command": np.zeros(self.capacity, np.int8),  # (S,)
            "action": np.full(self.capacity, -1, np.int16),  # (S,) -1: a final observation
            "reward": np.zeros(self.capacity, np.float32),  # (S,)
            "terminal": np.zeros(self.capacity, bool),  # (S,) final observation after a real termination
        }
        self.tree = SumTree(self.capacity)
        self.written = np.zeros(streams, np.int64)  # (streams,) entries each stream has written so far
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        """The number of sampleable transitions (priority > 0)."""
        return self.tree.count

    @property
    def nbytes_per_transition(self) -> int:
        """Bytes stored per slot over the entry arrays; the priority tree's ~16 bytes a slot are left
        out, a pixel replay has them too."""
        return sum(array.nbytes for array in self.storage.values()) // self.capacity

    def add(self, stream: int, first_step: int, chunk: dict[str, np.ndarray]) -> None:
        """Write the stream's consecutive entries first_step, first_step + 1, ... (one per row of each array in chunk).

        The overwritten slots lose their transitions at once; the new ones wait at priority 0 for set_priorities.
        """
        self._check_stream(stream)
        if first_step != self.written[stream]:
            raise ValueError(
                f"stream {stream}: chunk starts at step {first_step}, expected {self.written[stream]} "
                "(chunks arrive in order, nothing skipped)"
            )
        length = len(chunk["action"])
        if length > self.segment:
            raise ValueError(f"a chunk of {length} entries does not fit the stream's {self.segment} slots")
        slots = self._slots(stream, first_step + np.arange(length))  # (L,)
        self.tree.update(slots, 0.0)
        for name, array in self.storage.items():
            array[slots] = chunk[name]
        self.written[stream] += length

    def set_priorities(self, stream: int, steps: np.ndarray, losses: np.ndarray) -> None:
        """An actor's initial priorities for its transitions at steps (k,), from their losses (k,).

        Steps already overwritten, final observations and transitions not complete inside the ring are
        skipped (they keep priority 0); a step not written yet is a bug and raises.
        """
        self._check_stream(stream)
        steps, losses = np.asarray(steps, np.int64), np.asarray(losses, np.float64)  # (k,), (k,)
        written = self.written[stream]
        if np.any((steps < 0) | (steps >= written)):
            raise ValueError(f"stream {stream}: priorities for steps outside [0, {written}), which are not written yet")
        live = steps >= written - self.segment  # (k,) still in the ring
        slots = self._slots(stream, steps[live])  # (l,)
        complete = self._transitions(slots, steps[live])[3]  # (l,)
        self.tree.update(slots[complete], self._priority(losses[live][complete]))

    def update_priorities(self, slots: np.ndarray, losses: np.ndarray) -> None:
        """The learner's new priorities for the sampled slots (B,) from their losses (B,).

        A slot whose priority is 0 by now was overwritten while the learner trained on it: it keeps 0,
        since the new entry there may not have its look-ahead yet.
        """
        slots = np.asarray(slots, np.int64)  # (B,)
        live = self.tree.leaves[slots] > 0  # (B,)
        self.tree.update(slots[live], self._priority(np.asarray(losses, np.float64)[live]))

    def sample(self, batch_size: int, beta: float) -> dict[str, np.ndarray]:
        """A batch of transitions, drawn by stratified proportional sampling, with importance-sampling weights.

        [0, total) is split into batch_size equal strata with one uniform draw in each, which lowers the
        batch's variance against independent draws. Weights are (N P(i))^-beta over the batch maximum.
        """
        total = self.tree.total
        if total <= 0:
            raise ValueError(
                "nothing to sample: no transition has a priority yet (an actor sets them once the "
                "n-step look-ahead has arrived)"
            )
        values = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)  # (B,)
        slots = self.tree.find(values)  # (B,)
        stream, position = np.divmod(slots, self.segment)  # (B,), (B,)
        last = self.written[stream] - 1  # (B,) each slot's stream's latest step
        returns, discounts, offsets, _ = self._transitions(slots, last - (last - position) % self.segment)
        following = slots + offsets  # (B,) the bootstrap entries
        weights = (len(self) * self.tree.leaves[slots] / total) ** -beta  # (B,)
        return {
            "slots": slots,
            **transitions(self.storage, slots, following, returns, discounts),
            "weights": (weights / weights.max()).astype(np.float32),
        }  # (B,)

    def state_dict(self) -> dict:
        """Every array, the tree, the streams' counters and the generator's state: a resumed run samples as an
        uninterrupted one. The arrays are the live storage, not copies (GBs at paper scale): save before adding more."""
        return {**self.storage, "tree": self.tree.tree, "written": self.written, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        for name, array in {**self.storage, "written": self.written}.items():
            _copy_into(array, state[name], name)
        self.tree.load(state["tree"])
        self.rng.bit_generator.state = state["rng"]

    def _check_stream(self, stream: int) -> None:
        if not 0 <= stream < self.streams:
            raise ValueError(f"stream {stream} is not in [0, {self.streams})")

    def _slots(self, stream: int, steps: np.ndarray) -> np.ndarray:
        """steps (k,) of one stream -> their slots (k,)."""
        return stream * self.segment + steps % self.segment

    def _priority(self, losses: np.ndarray) -> np.ndarray:
        return np.maximum(losses, LOSS_EPSILON) ** self.priority_exponent

    def _transitions(
        self, slots: np.ndarray, steps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The transitions at slots (k,), which hold the entries steps (k,): as n_step_targets, read from the ring.

        An entry of the look-ahead is known if its stream has written it and it lies before the segment's end.
        """
        stream = slots // self.segment  # (k,)
        end = (stream + 1) * self.segment  # (k,) one past the segment's last slot
        ahead = np.arange(self.n_step + 1)  # (n+1,)
        window = slots[:, None] + ahead  # (k, n+1)
        known = (window < end[:, None]) & (steps[:, None] + ahead < self.written[stream][:, None])  # (k, n+1)
        window = np.minimum(window, end[:, None] - 1)
        s = self.storage
        return _lookahead(
            s["reward"][window], s["action"][window], s["terminal"][window], known, self.n_step, self.gamma
        )
