# ia_bench: one job of the pipeline. Compose with overrides, e.g.
#   python -m ia_bench encoder=notl reward=no_angle seed=2
#   python -m ia_bench stages=[drive] town=town02 traffic.vehicles=30 drive.scenarios=all
defaults:
  - town: town05
  - traffic: default
  - camera: default
  - encoder: all
  - reward: full
  - actions: steer27
  - apex: inline
  - _self_
  - scale: smoke  # after _self_: a scale sets the sizes (camera resolution, dataset, epochs)

seed: 1
stages: [collect, pretrain, train, evaluate]  # the whole pipeline; also: drive (the autopilot through the town's suite)
cache_dir: null  # stage outputs, keyed by the config that makes them; null: <launch dir>/.ia_bench_cache

# World settings (ia_bench.sim.spec.WorldSpec); the reward ablations live in world.reward.
world:
  mode: eval  # the drive stage runs the evaluation protocol's rules (count infractions)
  dt: 0.1
  max_speed_kmh: 40.0
  max_steer_deg: 70.0  # steer = 1 turns the front wheels this far
  episode_s: 300.0  # a training episode's time limit (truncated, not failed)
  eval_timeout_s: 900.0  # an evaluation episode's time limit (simulated seconds)
  stuck_s: 10.0  # standing this long with nothing to stop for ends a training episode
  command_distance_m: 30.0  # turn commands are issued this far before the intersection
  light_range_m: 45.0  # the traffic-light affordance sees lights this far ahead
  lost_route_m: 8.0  # evaluation: this far from the route (a wrong turn) ends the episode
  spawn: roads  # without a scenario, start on any road; "highway": on the loop (town04), the RL learning check
  reward:  # the terms' shapes; which terms (the ablations) is the reward group's choice
    slow_down_distance_m: 40.0  # the desired speed starts falling this far from a stop (the linear profile)...
    stop_buffer_m: 3.0  # ...and reaches 0 this far before it
    d_max_m: 2.0  # the position term reaches -1, and a training episode ends, at this lateral error
    angle_max_deg: 30.0  # the rotation term reaches -1 at this heading error
    termination_penalty: -1.0
    # Not the paper's: the desired speed also capped by the arcs ahead, sqrt(a_lat R + 2 a d), as the
    # autopilot drives (the oracle, 2 seeds: right turns 4/20 and 0/16 without it, 44/44 with it).
    curve_speed: true
    curve_lateral_accel_mps2: 2.0
    comfort_decel_mps2: 2.5  # the braking before a turn, and before a stop on the kinematic profile
    # How the desired speed falls before a stop: linear (the paper's) | kinematic, sqrt(2 a d), which
    # stops in finite time; the paper's, as kinematic did not help the oracle stop (docs/experiments).
    stop_profile: linear

# The drive stage: the autopilot through scenarios of the town's fixed suite (conf/scenarios/<town>.yaml).
drive:
  scenarios: [0]  # indices into the suite, or "all"
  video: false  # log the start of the first scenario as drive.mp4 (the human view: route, command, light, speed)
  video_s: 60.0  # ...its first this many simulated seconds

# The supervised phase: the dataset the autopilot collects, and the encoder's training.
dataset:
  towns: [town05, town02]  # the paper trains its encoder on a US and an EU town
  traffic: default
  # Viewpoint augmentation, mandatory for good RL (the paper); 2 m / 20 deg were no clear gain
  # (docs/experiments/2026-12-15-evaluation-protocol.md).
  lateral_augment_m: 1.0
  yaw_augment_deg: 10.0
  warmup_steps: 20
  validation_every: 10  # every 10th episode is validation
  seed: 0
  world_mode: train  # train | eval: the evaluation protocol's world, its pedestrians crossing ahead (the obstacle probe's data)
  workers: 2  # collector processes
  test_towns: [unseen_eu, unseen_us]  # a held-out test set from towns never trained on ([] for none): test_* metrics
  test_shards: 1
pretrain:
  lr: 5.0e-5  # the paper's; the mini scale raises it for its ~100x fewer updates
  adam_eps: 3.0e-4
  seed: 1  # the encoder's own seed: a sweep over `seed` (the RL phase's) trains each encoder once
  precision: fp32  # fp32 | bf16 (autocast; ~3x faster on CPUs with AVX512-BF16, ~14x slower on AVX2 ones) | auto: bf16 where the hardware computes in it
  device: cpu  # cpu | cuda
  class_weighting: none  # the segmentation loss's: none (the paper's) | inverse_sqrt (rare classes up-weighted; the mini scale's)
  lr_schedule: constant  # constant (the paper's) | cosine (to 0 over the run; the mini scale's)
  light_state_weighting: none  # the light-state loss's: none (the paper's) | balanced (red and green count alike)

mlflow:
  tracking_uri: null  # null: $MLFLOW_TRACKING_URI if set, else sqlite:///<launch dir>/mlflow.db
  experiment: ia_bench

hydra:
  job:
    chdir: false
  callbacks:
    mlflow_sweep:  # a multirun: the experiment and a parent run created before any job starts
      _target_: ia_bench.pipeline.callbacks.MlflowSweep

# The RL phase's towns: null trains in the job's town; a list (the paper's Table 3: [town02, town04,
# town05]) deals the towns over the actors' envs, with apex.actors actors per town and the replay
# of rl.memory_multi_town. Evaluation stays on the job's town's suite (evaluate.suite).
train_towns: null

# The oracle control (encoder=explicit): Gaussian noise, drawn each frame, on the lateral distance
# (m) and the rotation (deg) it reads; [0, 0]: exact. [0.53, 3.1]: as imprecise as the mini
# scale's `all` heads (MAE 0.42 m and 2.5 degrees).
oracle_noise: [0.0, 0.0]

# The RL phase (ia_bench.rl.spec.AgentSpec): Rainbow-IQN on the frozen encoder's features. The
# defaults are the paper's; conf/scale/ shrinks the sizes. Ape-X actors: the apex group.
rl:
  hidden: 1024
  branch_hidden: 512
  embedding: 64
  noisy_std: 0.1
  n_taus: 64
  n_target_taus: 64
  k_taus: 32
  kappa: 1.0
  n_step: 3
  gamma: 0.99
  optimizer: radam  # radam (the paper) | adam
  lr: 5.0e-5
  adam_eps: 3.0e-4
  batch_size: 32
  grad_clip: 10.0
  memory: 90000  # the replay's transitions, training in one town
  memory_multi_town: 450000  # ...in several (train_towns), the paper's Table 3
  priority_exponent: 0.2
  beta_start: 0.4
  learn_start: 80000
  update_every: 4
  target_update: 32000
  steps: 20000000
  snapshot_every: 1000000
  checkpoint_every: 100000
  checkpoint_replay: false
  encoder_precision: fp32  # the actors' frozen encoder: fp32 | bf16 | auto (as pretrain.precision)
  device: auto  # the learner, the actors' networks and the frozen encoder: cpu | cuda | auto (the GPU where torch sees one)
  encoder_runtime: auto  # the frozen encoder's inference: torch | openvino | auto (OpenVINO on the CPU where installed: ~2x torch)

# The test protocol (ia_bench.evaluation): suites in conf/scenarios/, test weathers, the world in
# eval mode (only going off-road ends an episode; world.eval_timeout_s its time limit).
evaluate:
  policies: [agent, autopilot, random]  # the rows: the trained agent (bagged), the expert, a random policy
  suite: null  # conf/scenarios/<suite>.yaml; null: the job's town's
  scenarios: all  # indices into the suite, or "all"
  runs: 10  # each scenario this many times (weather and traffic redrawn from the seed)
  timeout_s: null  # an episode's time limit in simulated seconds; null: world.eval_timeout_s (900 s, the paper's)
  highway: true  # also town04's loop (town04_highway): the Osc. measure, as highway_<policy>_osc_deg
  bagging: q_mean  # q_mean | release (the authors' code) | none: how the 3 last snapshots are averaged
  curves: false  # also every snapshot's bag on the suite: curve_<metric> over actor steps (Figure 7)
  curve_runs: 1
  agent: null  # an agent folder (.ia_bench_cache/agent/<key>) to evaluate instead of this job's
  step: null  # the actor step of the snapshot the agent's bag ends at (evaluate.curves gives them all); null: the last
  workers: 2  # episode worker processes
  video_s: 0.0  # film the first episode of each policy this long (eval/<policy>-<suite>.mp4)
