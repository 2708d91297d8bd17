# @package _global_
# Seconds to a few minutes on 2 CPU cores: tests and CI.
camera:
  resolution: 64
dataset:
  shards: 2
  episodes_per_shard: 2
  episode_steps: 40
pretrain:
  epochs: 2
  batch_size: 16
