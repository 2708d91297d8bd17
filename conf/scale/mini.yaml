# @package _global_
# An hour-class CPU run that must show learning: tens of thousands of frames at 96x96.
camera:
  resolution: 96
dataset:
  shards: 40
  episodes_per_shard: 5
  episode_steps: 150
pretrain:
  epochs: 8
  batch_size: 32
