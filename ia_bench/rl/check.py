"""``python -m ia_bench.rl.check AGENT_FOLDER``: how far an agent drives before an episode ends.

The RL phase's learning check: each snapshot of a trained agent (greedy: the noisy layers'
mean weights) and a uniformly random policy drive ``--episodes`` episodes of the agent's own
training world (its terminations: collision, red light, beyond D_max, stuck), each up to
``--max-steps``, and the mean distance driven is printed per snapshot: the learning curve.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ia_bench.env import UrbanDrivingEnv
from ia_bench.rl.apex import observer
from ia_bench.rl.learner import make_network
from ia_bench.rl.snapshots import load_config, load_snapshot
from ia_bench.rl.spec import ActorConfig


@torch.no_grad()
def distances(config: ActorConfig, snapshot: Path | None, episodes: int, max_steps: int, seed: int = 0) -> list[float]:
    """Metres driven per episode by a snapshot's greedy policy (or, with None, a random one)."""
    env = UrbanDrivingEnv(**config.env)
    rng = np.random.default_rng(seed)
    if snapshot is not None:
        network = make_network(config).eval()
        network.load_state_dict(load_snapshot(snapshot, config)[0])
        observe = observer(config)
        taus = torch.linspace(0.0, 1.0, config.agent.k_taus + 2)[1:-1][None]  # (1, K) evenly spread: a deterministic mean
    out = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + episode)
        for _ in range(max_steps):
            if snapshot is None:
                action = rng.integers(config.actions.n)
            else:
                state = torch.from_numpy(observe(obs["image"][None]))
                q = network.q_values(state, torch.from_numpy(obs["speed"][None]), torch.from_numpy(obs["steer"][None]),
                                     torch.tensor([obs["command"]]), taus)  # (1, A)
                action = int(q.argmax())
            obs, _, terminated, truncated, _ = env.step(config.actions.control(np.array([action]), obs["steer"][-1:])[0])
            if terminated or truncated:
                break
        out.append(float(env.world.stats.distance))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m ia_bench.rl.check", description=__doc__)
    parser.add_argument("agent", type=Path, help="an agent's folder (.ia_bench_cache/agent/<key>)")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--max-steps", type=int, default=900, help="per episode (10 per simulated second)")
    parser.add_argument("--seed", type=int, default=100, help="episode seeds, apart from training's")
    args = parser.parse_args(argv)
    config = load_config(args.agent)
    rows = [("random", None)] + [(str(int(p.stem.split("-")[1])), p) for p in sorted(args.agent.glob("snapshot-*.pt"))]
    print(f"{'policy (actor step)':>20}  mean distance (m) over {args.episodes} episodes, each up to {args.max_steps} steps")
    for name, path in rows:
        d = distances(config, path, args.episodes, args.max_steps, args.seed)
        print(f"{name:>20}  {np.mean(d):8.1f}   ({', '.join(f'{x:.0f}' for x in d)})", flush=True)


if __name__ == "__main__":
    main()
