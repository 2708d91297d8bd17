# Table 1: what the encoder is trained on. One job per encoder variant, each through the whole
# pipeline (the dataset is collected once, each encoder trained once):
#   python -m ia_bench -m --config-dir sweeps --config-name table1_encoders [scale=mini]
defaults:
  - config
  - _self_
hydra:
  sweeper:
    params:
      encoder: random,noseg,notl,all
mlflow:
  experiment: table1_encoders
