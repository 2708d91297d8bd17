# Table 2: reward shaping and action sets, on the `all` encoder. Each row of the table is an
# option of the `table2` group beside this file (the full reward with 27 absolute steering
# values is the reference row):
#   python -m ia_bench -m --config-dir sweeps --config-name table2_reward_actions [scale=mini]
defaults:
  - config
  - _self_
hydra:
  sweeper:
    params:
      +table2: reference,constant_speed,no_angle,derivative27,steer9
mlflow:
  experiment: table2_reward_actions
