# @package _global_
# The paper's sizes: ~1M frames of 288x288 (offsets -10, -2, -1, 0), 20 epochs. GPU class.
camera:
  resolution: 288
  frame_offsets: [-10, -2, -1, 0]
dataset:
  shards: 1000
  episodes_per_shard: 5
  episode_steps: 200
  test_shards: 50
pretrain:
  epochs: 20
  batch_size: 32
