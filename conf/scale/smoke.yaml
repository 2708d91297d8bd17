# @package _global_
# Seconds to a few minutes on 2 CPU cores: tests and CI.
camera:
  resolution: 64
encoder:
  state_grid: 2  # the max pool kept at 64 px: a quarter of the encoder's cost
dataset:
  shards: 2
  episodes_per_shard: 2
  episode_steps: 40
pretrain:
  epochs: 2
  batch_size: 16
rl:
  hidden: 64
  branch_hidden: 32
  n_taus: 8
  n_target_taus: 8
  k_taus: 8
  memory: 2000
  memory_multi_town: 4000
  learn_start: 200
  target_update: 400
  steps: 600
  snapshot_every: 200
  checkpoint_every: 200
apex:
  actors: 2
  local_buffer: 100
  sync_every: 100
evaluate:
  scenarios: [0]
  runs: 1
  highway: false
  workers: 1
  timeout_s: 60.0  # a simulated minute per episode (the paper's protocol: 900 s)
