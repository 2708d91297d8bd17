# ia_bench: one job of the pipeline. Compose with overrides, e.g.
#   python -m ia_bench town=town02 traffic.vehicles=30 drive.scenarios=all
defaults:
  - town: town05
  - traffic: default
  - camera: default
  - _self_

seed: 1
stages: [drive]  # later issues add collect, pretrain, train, evaluate

# World settings (ia_bench.sim.spec.WorldSpec); the reward ablations live in world.reward.
world:
  mode: eval  # the drive stage runs the evaluation protocol's rules (count infractions)
  dt: 0.1
  max_speed_kmh: 40.0

# The drive stage: the autopilot through scenarios of the town's fixed suite.
drive:
  scenarios: [0]  # indices into the suite, or "all"
  suite_size: 10
  suite_seed: 0  # the suite is drawn once from this seed: fixed per town
  video: false  # log the start of the first scenario as drive.mp4 (the human view: route, command, light, speed)
  video_s: 60.0  # ...its first this many simulated seconds

mlflow:
  tracking_uri: null  # null: $MLFLOW_TRACKING_URI if set, else sqlite:///<launch dir>/mlflow.db
  experiment: ia_bench

hydra:
  job:
    chdir: false
