# @package _global_
# Two actor processes beside the learner, 4 envs each (one of 8: 113 env steps/s, two of 4: 122).
defaults:
  - override /apex: process
# An hour-class CPU run that must show learning: ~96k frames, each encoder variant in about an
# hour on 2 cores. 1 epoch of 32 is ~3k updates against the paper's ~600k, so the learning rate
# is 10x the paper's 5e-5 (measured: at 5e-5, 3 epochs of 6k frames reached a validation mIoU of
# 0.35), falling to 0 (cosine) so that the last epoch's weights are settled. Vehicles,
# pedestrians and lights cover ~1% of the pixels: without class weights the segmentation never
# predicts them in so few updates (IoU 0, measured).
# 64 px with the stem's max pool kept (a 2 x 2 state, 2048 features), for the RL loop: on 1 AVX2
# core the encoder takes 9 ms a frame (OpenVINO: 5.5) against 47 at 96 px, and a learner update
# 52 ms against 170 (measured 2026-12-19; 96 px and 8192 features were this preset's before).
camera:
  resolution: 64
# The lateral-distance loss 20x the paper's: at 1, after 5 epochs the lateral head's validation
# error was 0.42 m against 0.43 m for always guessing the median (the features held little of
# the offset: a ridge probe's correlation 0.62), and RL could not keep the lane; at 20 it is
# 0.14 m, and segmentation and lights gained too (measured, see the README's supervised section).
encoder:
  lateral_weight: 20.0
  state_grid: 2
# 800 episodes seen once, not 160 seen 5 times (the same ~2.7k updates): at 160 the encoder
# memorised its training frames' lights (100% on them, 86.6% on new episodes of a training town)
# and read 88.8% of the unseen towns' lights; at 400 seen twice, 93.8%; at 800 once, 95.9%
# (measured at 96 px, see the README). The training split is then ~5.6 GB in memory (12.7 at 96 px).
dataset:
  shards: 160
  episodes_per_shard: 5
  episode_steps: 120
  # 60 episodes of the unseen towns (30 EU, 30 US). With 20, the light-state bar hung on 3 of
  # them: the US town's 71 frames of green lights, nearly all missed (measured on c647e81b3dc8c92d).
  test_shards: 12
pretrain:
  epochs: 1
  batch_size: 32
  lr: 5.0e-4
  lr_schedule: cosine
  class_weighting: inverse_sqrt
  precision: auto  # bf16 on a CPU with AVX512-BF16 or AMX (3x faster there), else fp32
# RL on CPU: a smaller head (256 / 128, N = N' = K = 8) and schedule, the learning rate 4x the
# paper's for ~100x fewer updates (the learning check: lane following on town04's highway loop,
# see the README).
rl:
  hidden: 256
  branch_hidden: 128
  n_taus: 8
  n_target_taus: 8
  k_taus: 8
  lr: 2.0e-4
  update_every: 8  # 4 samples per env step: on 2 AVX2 cores 122 env steps/s, 15 updates/s (every 16: 172 and 11; every 4: 75 and 19)
  memory: 100000
  memory_multi_town: 200000
  learn_start: 2000
  target_update: 8000  # actor steps: 1,000 updates between target syncs (the paper's: 8,000)
  steps: 300000
  snapshot_every: 25000
  checkpoint_every: 25000
  encoder_precision: auto
apex:
  actors: 2
  envs_per_actor: 4
  local_buffer: 200
  sync_every: 200
