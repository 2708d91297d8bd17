"""The RL network on the implicit affordances: a conditional IQN with noisy layers, no dueling.

Following the authors' released rainbow-iqn-apex code:

    state     = torso(x)                                             (B, S), ``ia_bench.rl.inputs``
    phi(tau)  = ReLU(Linear_64->S(cos(pi * i * tau)), i = 1..64)     the IQN quantile embedding
    h         = ReLU(Noisy_S->H(state * phi(tau)))                    state: the frozen features
    z         = [h, speeds x 10, steers x 10]                        the last 4 of each, tiled
    Z(s, a)   = Noisy_512->A(ReLU(Noisy_(H+80)->512(z)))[command]     one branch per command

With implicit affordances, x is the frozen encoder's features and the torso only casts them;
the Figure 7 baselines read pixels with a torso that the loss trains too.

Each sample goes through the branch of its own command only, where the release computes every
branch and masks (the result is identical). A learner update is 1.3x faster so at the paper's
size and 1.08x at the mini scale's, on 2 CPU cores (``python -m ia_bench.bench rl``): the
8192-wide trunk, shared by both, takes most of the time.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ia_bench.rl.inputs import FeatureTorso, OneLayerTorso
from ia_bench.vocab import Command


def factorised_noise(sizes: list[int], generator: torch.Generator | None) -> list[torch.Tensor]:
    """f(e) = sgn(e) sqrt|e|, e ~ N(0, 1), for noise vectors of the given ``sizes``: one draw and
    four ops for all of a network's vectors, not five ops per vector (0.56 -> 0.22 ms for the mini
    network on one AVX2 core, twice a learner update)."""
    e = torch.randn(sum(sizes), generator=generator)
    return list((e.sign() * e.abs().sqrt()).split(sizes))


class NoisyLinear(nn.Module):
    """Factorised Gaussian NoisyNet layer (Fortunato et al. 2018, eq. 10-11):
    ``y = (mu_w + sigma_w * f(e_out) f(e_in)^T) x + mu_b + sigma_b * f(e_out)``, f(x) = sgn(x) sqrt|x|.
    Without noise in eval mode (the mean weights)."""

    def __init__(self, inputs: int, outputs: int, std_init: float = 0.1):
        super().__init__()
        self.inputs, self.outputs, self.std_init = inputs, outputs, std_init
        self.weight_mu = nn.Parameter(torch.empty(outputs, inputs))
        self.weight_sigma = nn.Parameter(torch.empty(outputs, inputs))
        self.bias_mu = nn.Parameter(torch.empty(outputs))
        self.bias_sigma = nn.Parameter(torch.empty(outputs))
        self.register_buffer("epsilon_in", torch.zeros(inputs))
        self.register_buffer("epsilon_out", torch.zeros(outputs))
        self._cache_key, self._cache = None, None  # _frozen_noisy's
        bound = 1.0 / math.sqrt(inputs)
        nn.init.uniform_(self.weight_mu, -bound, bound)
        nn.init.uniform_(self.bias_mu, -bound, bound)
        nn.init.constant_(self.weight_sigma, std_init / math.sqrt(inputs))
        nn.init.constant_(self.bias_sigma, std_init / math.sqrt(outputs))

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        self.set_noise(*factorised_noise([self.inputs, self.outputs], generator))

    def set_noise(self, epsilon_in: torch.Tensor, epsilon_out: torch.Tensor) -> None:
        self.epsilon_in.copy_(epsilon_in)
        self.epsilon_out.copy_(epsilon_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        if torch.is_grad_enabled():  # the learner's update: autograd through the noisy weights
            weight, bias = self._formed()
            self._cache, self._cache_key = (weight.detach(), bias.detach()), self._version_key()
            return F.linear(x, weight, bias)
        return F.linear(x, *self._frozen_noisy())

    def _formed(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The noisy weight (out, in) and bias (out,) of the current noise draw."""
        weight = torch.addcmul(self.weight_mu, self.weight_sigma, torch.outer(self.epsilon_out, self.epsilon_in))
        return weight, self.bias_mu + self.bias_sigma * self.epsilon_out

    def _version_key(self) -> tuple:
        """What the noisy weights are a function of: each tensor's storage and in-place version."""
        tensors = (self.weight_mu, self.weight_sigma, self.bias_mu, self.bias_sigma, self.epsilon_in, self.epsilon_out)
        return tuple((t.data_ptr(), t._version) for t in tensors)

    def _frozen_noisy(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The noisy (weight, bias) without autograd, formed once per noise draw and weight
        change (tensor versions) and reused: an actor's passes between noise resets, the
        learner's target passes, and its double-Q selection pass, which reads the weights its
        gradient pass formed (``iqn_loss`` runs that one first). Measured at 2048 -> 256 on one
        AVX2 core: the factorised form's second matmul made the two target passes 25 ms of a
        56 ms update; sharing the gradient pass's weights saved 8% more of it."""
        key = self._version_key()
        if self._cache_key != key:
            self._cache, self._cache_key = self._formed(), key
        return self._cache


class ConditionalIQN(nn.Module):
    """(x (B, ...), speed (B, 4), steer (B, 4), command (B,), taus (B, N)) -> quantiles (B, N, A);
    ``torso`` maps x to the state (B, S), S = ``state_size`` (default: x is the state, cast to float32)."""

    def __init__(
        self,
        actions: int,
        state_size: int = 8192,
        hidden: int = 1024,
        branch_hidden: int = 512,
        embedding: int = 64,
        history: int = 4,
        history_tiles: int = 10,
        noisy_std: float = 0.1,
        speed_scale: float = 40.0 / 3.6,
        torso: nn.Module | None = None,
    ):
        super().__init__()
        self.torso = torso if torso is not None else FeatureTorso()
        self.actions, self.embedding, self.history_tiles, self.speed_scale = (
            actions,
            embedding,
            history_tiles,
            speed_scale,
        )
        self.register_buffer("frequencies", math.pi * torch.arange(1, embedding + 1, dtype=torch.float32))  # pi * i
        self.tau_embedding = nn.Linear(embedding, state_size)
        self.hidden = NoisyLinear(state_size, hidden, noisy_std)
        extra = 2 * history * history_tiles
        self.branches = nn.ModuleList(
            nn.Sequential(
                NoisyLinear(hidden + extra, branch_hidden, noisy_std),
                nn.ReLU(),
                NoisyLinear(branch_hidden, actions, noisy_std),
            )
            for _ in Command
        )

    def noisy_layers(self) -> list[NoisyLinear]:
        return [m for m in self.modules() if isinstance(m, NoisyLinear)]

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """A new noise draw for every noisy layer, all from one ``factorised_noise``."""
        layers = self.noisy_layers()
        noise = factorised_noise([n for layer in layers for n in (layer.inputs, layer.outputs)], generator)
        for layer, epsilon_in, epsilon_out in zip(layers, noise[::2], noise[1::2]):
            layer.set_noise(epsilon_in, epsilon_out)

    def trunk(self, x: torch.Tensor, speed: torch.Tensor, steer: torch.Tensor, taus: torch.Tensor) -> torch.Tensor:
        """What every branch reads: z (B, N, H + 80)."""
        b, n = taus.shape
        state = self.torso(x)  # (B, S)
        phi = F.relu(self.tau_embedding(torch.cos(taus[..., None] * self.frequencies)))  # (B, N, S)
        h = F.relu(self.hidden(state[:, None, :] * phi))  # (B, N, H)
        # (B, 80)
        history = torch.cat([speed / self.speed_scale, steer], dim=1).repeat_interleave(self.history_tiles, dim=1)
        return torch.cat([h, history[:, None, :].expand(b, n, -1)], dim=2)  # (B, N, H + 80)

    def forward(
        self, x: torch.Tensor, speed: torch.Tensor, steer: torch.Tensor, command: torch.Tensor, taus: torch.Tensor
    ) -> torch.Tensor:
        z = self.trunk(x, speed, steer, taus)  # (B, N, H + 80)
        order = torch.argsort(command, stable=True)  # (B,) the samples grouped by command
        counts = torch.bincount(command, minlength=len(self.branches)).tolist()
        groups = z[order].split(counts)  # per command c: (B_c, N, H + 80)
        out = torch.cat([self.branches[c](group) for c, group in enumerate(groups) if counts[c]])  # (B, N, A), grouped
        return out[torch.argsort(order)]  # (B, N, A) in the batch's order

    def q_values(self, x, speed, steer, command, taus: torch.Tensor) -> torch.Tensor:
        """Q(s, a) = the mean of Z over the K sampled taus (B, K): (B, A)."""
        return self(x, speed, steer, command, taus).mean(dim=1)


BLOCK_ROWS = 4  # StackedIQN's rows per matmul: evaluate.episodes_per_worker's default, so that a worker's
# episodes read the weights once a step


class StackedIQN(nn.Module):
    """M trained ConditionalIQNs of one architecture, greedy (the noisy layers' mean weights),
    evaluated together for snapshot bagging, where every snapshot reads the same state: each
    layer is one batched matmul over the M snapshots instead of M forwards of small ops
    (``python -m ia_bench.bench eval``). For the torsos without weights (the frozen features) and
    the one-layer torsos (``OneLayerTorso``: the features' projection, the affordances'
    widening), one more stacked layer; a convolutional torso differs between snapshots and runs
    in each.

    At a decision the encoder's pass has just evicted the heads' weights from the caches, so a
    bag's extra cost is mostly their reads: the one-layer torsos' M layers (6 MB at the mini
    scale's 2048 -> 256 projection) run as one matmul over their concatenated weights, one stream
    of them: the overhead from ~14% to ~10% at the mini scale (``python -m ia_bench.bench eval``,
    one AVX2 core). The branch's work per snapshot is cut where the algebra allows: its history's
    part once per sample instead of once per tau, and its last layer, linear, on the mean of the
    K taus' hidden rows: the overhead 14.0 -> 12.6% (medians, one AVX512-BF16 EPYC core).

    The protocol's workers decide for several episodes at once (``AgentPolicy.act_together``),
    which may not change a row's rounding: a block of rows reads the M projections' weights once,
    where a row alone read them again each time (6 MB a row at the mini scale)."""

    def __init__(self, networks: list[ConditionalIQN]):
        super().__init__()
        first = networks[0]
        one_layer_torso = isinstance(first.torso, OneLayerTorso)
        if not one_layer_torso and any(True for _ in first.torso.parameters()):
            raise ValueError("the snapshots' torsos have weights of their own: evaluate them one by one")
        self.torso = FeatureTorso() if one_layer_torso else first.torso
        self.history_tiles, self.speed_scale = first.history_tiles, first.speed_scale
        self.register_buffer("frequencies", first.frequencies.clone())

        def stacked(name: str, get) -> None:
            self.register_buffer(name, torch.stack([get(n).detach() for n in networks]))

        self.one_layer_torso = one_layer_torso
        if one_layer_torso:  # the M layers as one (M S, S_in): they all read the same state
            self.register_buffer("projection_weight", torch.cat([n.torso.layer.weight.detach() for n in networks]))
            self.register_buffer("projection_bias", torch.cat([n.torso.layer.bias.detach() for n in networks]))

        stacked("tau_weight", lambda n: n.tau_embedding.weight.T)  # (M, E, S)
        stacked("tau_bias", lambda n: n.tau_embedding.bias[None])  # (M, 1, S)
        stacked("hidden_weight", lambda n: n.hidden.weight_mu.T)  # (M, S, H)
        stacked("hidden_bias", lambda n: n.hidden.bias_mu[None])  # (M, 1, H)
        h = first.hidden.outputs
        for c in range(len(first.branches)):  # the first layer's weights split: on h, and on the history
            stacked(f"branch{c}_w1h", lambda n, c=c: n.branches[c][0].weight_mu.T[:h])  # (M, H, H_b)
            stacked(f"branch{c}_w1x", lambda n, c=c: n.branches[c][0].weight_mu.T[h:])  # (M, 80, H_b)
            stacked(f"branch{c}_b1", lambda n, c=c: n.branches[c][0].bias_mu[None])  # (M, 1, H_b)
            stacked(f"branch{c}_w2", lambda n, c=c: n.branches[c][2].weight_mu.T)  # (M, H_b, A)
            stacked(f"branch{c}_b2", lambda n, c=c: n.branches[c][2].bias_mu[None])  # (M, 1, A)
        self.commands = len(first.branches)
        self._phi_key, self._phi = None, None  # phi(tau) of the last taus: evaluation's are fixed

    def _embedding(self, taus: torch.Tensor) -> torch.Tensor:
        """phi(tau) (M, B K, S) of every snapshot, computed again only for other taus (the
        protocol's are the same K evenly spread taus at every decision)."""
        # by value
        if self._phi_key is None or self._phi_key.shape != taus.shape or not torch.equal(self._phi_key, taus):
            (b, k), m = taus.shape, self.tau_weight.shape[0]
            cos = torch.cos(taus[..., None] * self.frequencies).reshape(1, b * k, -1).expand(m, -1, -1)  # (M, B K, E)
            self._phi, self._phi_key = (
                F.relu(torch.baddbmm(self.tau_bias, cos, self.tau_weight)),
                taus.clone(),
            )  # (M, B K, S)
        return self._phi

    def q_values(
        self, x: torch.Tensor, speed: torch.Tensor, steer: torch.Tensor, command: torch.Tensor, taus: torch.Tensor
    ) -> torch.Tensor:
        """Every snapshot's Q(s, a), the mean of its Z over the K taus (B, K): (M, B, A). A row's
        values are those it gets alone, bit for bit, whatever the batch: the layers run on blocks
        of ``BLOCK_ROWS`` rows, the last padded with copies of its last row (a matmul's rounding
        depends on its shape, not on the other rows; the copies keep a block's taus those of the
        others, so that phi(tau) stays cached), the branches on one row at a time."""
        b = len(x)
        pad = -b % BLOCK_ROWS

        def padded(t: torch.Tensor) -> torch.Tensor:
            return torch.cat([t, t[-1:].expand(pad, *t.shape[1:])]) if pad else t

        x, speed, steer, taus = padded(x), padded(speed), padded(steer), padded(taus)
        rows = [slice(r, r + BLOCK_ROWS) for r in range(0, b, BLOCK_ROWS)]
        blocks = [self._block_q_values(x[r], speed[r], steer[r], command[r], taus[r]) for r in rows]
        return torch.cat(blocks, dim=1)  # (M, B, A)

    def _block_q_values(
        self, x: torch.Tensor, speed: torch.Tensor, steer: torch.Tensor, command: torch.Tensor, taus: torch.Tensor
    ) -> torch.Tensor:
        """(M, R, A) for the R = len(command) real rows of a block of ``BLOCK_ROWS`` rows."""
        (b, k), m = taus.shape, self.tau_weight.shape[0]
        state = self.torso(x)  # (b, S), or (b, S_in) before a one-layer torso
        if self.one_layer_torso:
            projected = F.relu(F.linear(state, self.projection_weight, self.projection_bias))  # (b, M S)
            state = projected.reshape(b, m, -1).transpose(0, 1)  # (M, b, S)
        else:
            state = state[None]  # (1, b, S)
        phi = self._embedding(taus).view(m, b, k, -1)  # (M, b, K, S)
        mixed = (phi * state[:, :, None, :]).view(m, b * k, -1)  # (M, b K, S): state * phi(tau)
        h = F.relu(torch.baddbmm(self.hidden_bias, mixed, self.hidden_weight)).view(m, b, k, -1)  # (M, b, K, H)
        # (b, 80)
        history = torch.cat([speed / self.speed_scale, steer], dim=1).repeat_interleave(self.history_tiles, dim=1)
        q = h.new_empty(m, len(command), self.branch2_b2.shape[-1])  # (M, R, A)
        for r, c in enumerate(command.tolist()):  # each row through its command's branch
            w1h, w1x, b1, w2, b2 = (getattr(self, f"branch{c}_{name}") for name in ("w1h", "w1x", "b1", "w2", "b2"))
            # W_1 [h, history] + b_1 = W_1h h + (W_1x history + b_1): the history's part once per row, not per tau
            from_history = torch.baddbmm(b1, history[r : r + 1].expand(m, -1, -1), w1x)  # (M, 1, H_b)
            hidden = F.relu(torch.bmm(h[:, r], w1h) + from_history)  # (M, K, H_b)
            # Q = mean_k (W_2 hidden_k + b_2) = W_2 (mean_k hidden_k) + b_2: the last layer on one row per sample
            q[:, r] = torch.baddbmm(b2, hidden.mean(dim=1, keepdim=True), w2)[:, 0]  # (M, A)
        return q
