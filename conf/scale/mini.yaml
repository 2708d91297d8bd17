# @package _global_
# An hour-class CPU run that must show learning: ~12k frames at 96x96, three encoder variants
# in about an hour on 2 cores with bf16 autocast. 4 epochs of 32 are ~1.5k updates against the
# paper's ~600k, so the learning rate is 10x the paper's 5e-5 (measured: at 5e-5, 3 epochs of
# 6k frames reached a validation mIoU of 0.35).
camera:
  resolution: 96
dataset:
  shards: 20
  episodes_per_shard: 5
  episode_steps: 120
  test_shards: 4
pretrain:
  epochs: 4
  batch_size: 32
  lr: 5.0e-4
  precision: bf16
