# ia_bench: one job of the pipeline. Compose with overrides, e.g.
#   python -m ia_bench encoder=notl reward=no_angle seed=2
#   python -m ia_bench stages=[drive] town=town02 traffic.vehicles=30 drive.scenarios=all
defaults:
  - specs  # the world's and the RL phase's defaults, from their specs (ia_bench.pipeline.schema)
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

# World settings: their defaults are ia_bench.sim.spec.WorldSpec's (the reward's: RewardSpec's, its
# ablations the reward group's); the app changes only this one.
world:
  mode: eval  # the drive stage runs the evaluation protocol's rules (count infractions)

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
  # (docs/experiments/2026-12-15-evaluation-protocol.md), 3 m / 15 deg a loss (2026-12-22-pixel-agent-aug3.md).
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

# The RL phase (rl.*): Rainbow-IQN on the frozen encoder's features, its defaults the paper's, in
# ia_bench.rl.spec.AgentSpec; conf/scale/ shrinks the sizes. Ape-X actors: the apex group.

# The test protocol (ia_bench.evaluation): suites in conf/scenarios/, test weathers, the world in
# eval mode (only going off-road ends an episode; world.eval_timeout_s its time limit).
evaluate:
  policies: [agent, autopilot, random]  # the rows: the trained agent (bagged), the expert, a random policy
  suite: null  # conf/scenarios/<suite>.yaml; null: the job's town's
  scenarios: all  # indices into the suite, or "all"
  runs: 10  # each scenario this many times (weather and traffic redrawn from the seed)
  timeout_s: null  # an episode's time limit in simulated seconds; null: world.eval_timeout_s (900 s, the paper's); caps a benchmark route's
  highway: true  # also town04's loop (town04_highway): the Osc. measure, as highway_<policy>_osc_deg
  weathers: test  # a WEATHER_SETS name: the protocol's; the CARLA benchmark's conditions are train and test
  benchmark: null  # corl2017 | nocrash: its tasks (conf/benchmarks/) for the suite: <policy>_<benchmark>_<task>_success_pct
  benchmark_town: null  # the benchmark's town (town01, town02); null: the job's town
  benchmark_runs: 4  # episodes per route: CARLA's one per weather of the set (ours: 4 a set, each drawn at random)
  bagging: q_mean  # q_mean | release (the authors' code) | none: how the 3 last snapshots are averaged
  noisy: false  # true: the agent's noisy layers sampled as its actors sampled them (the authors' test); false: their mean
  curves: false  # also every snapshot's bag on the suite: curve_<metric> over actor steps (Figure 7)
  curve_runs: 1
  curve_at: null  # fractions of rl.steps (e.g. [0.5, 1.0]: the stability study's); null: every snapshot
  agent: null  # an agent folder (.ia_bench_cache/agent/<key>) to evaluate instead of this job's
  step: null  # the actor step of the snapshot the agent's bag ends at (evaluate.curves gives them all); null: the last
  workers: 2  # episode worker processes
  episodes_per_worker: 4  # an agent's episodes a worker drives in lockstep: x1.16 env steps/s for a stopped agent's (int8, one core)
  video_s: 0.0  # film the first episode of each policy this long (eval/<policy>-<suite>.mp4)
