# @package _global_
# The mini scale: each encoder in about an hour, the oracle in under an hour, on 2 CPU cores.
# Every value below was chosen by measurement: docs/experiments/2026-12-14-supervised-phase.md
# (the encoder, the dataset), 2026-12-19-rl-loop-speed.md (the RL loop, the learning check),
# 2026-12-24-learning-check-ratio.md (the replay ratio, the projection, the schedule).
defaults:
  - override /apex: process  # actors in processes beside the learner: both cores busy
camera:
  resolution: 64  # the stem's max pool kept: 9 ms a frame on one AVX2 core against 47 at 96 px
encoder:
  lateral_weight: 20.0  # at the paper's 1 the lateral head learned nothing in ~3k updates
  state_grid: 2  # 2048 features: a learner update 52 ms against 170 at the paper's 8192
dataset:
  shards: 160  # 800 episodes seen once: fewer, seen more often, and the encoder memorised their lights
  episodes_per_shard: 5
  episode_steps: 120
  test_shards: 12  # 60 episodes of the unseen towns: with 20, the light-state bar hung on a few episodes
pretrain:
  epochs: 1
  batch_size: 32
  lr: 5.0e-4  # 10x the paper's for ~200x fewer updates
  lr_schedule: cosine  # to 0, so that the last weights are settled
  class_weighting: inverse_sqrt  # vehicles, pedestrians and lights (~1% of the pixels) were never predicted without it
  precision: auto  # bf16 on a CPU with AVX512-BF16 or AMX (3x faster there), else fp32
rl:  # a smaller head and schedule; the learning rate 4x the paper's for ~100x fewer updates
  hidden: 256
  branch_hidden: 128
  n_taus: 8
  n_target_taus: 8
  k_taus: 8
  lr: 2.0e-4
  update_every: 16  # 2 samples per env step: the learning check and the oracle gate met on 2 seeds at this ratio
  memory: 100000
  memory_multi_town: 200000
  learn_start: 2000
  target_update: 16000  # actor steps: 1,000 updates between target syncs (the paper's: 8,000)
  steps: 800000  # the oracle's gate met by then on 2 seeds, in 42 min of RL (docs/experiments/2026-12-24-learning-check-ratio.md)
  state_projection: 256  # the features through a 2048 -> 256 layer RL trains: the learner ~1.8x faster than without them
  snapshot_every: 25000
  checkpoint_every: 25000
  encoder_precision: auto
apex:
  actors: 2
  envs_per_actor: 4  # two actors of 4 envs beside the learner ran faster than one of 8
  local_buffer: 200
  sync_every: 200
