# The supplementary table: temporal inputs and outputs, and U-Net skip connections in the decoder:
#   python -m ia_bench -m --config-dir sweeps --config-name supplementary_temporal [scale=mini]
defaults:
  - config
  - _self_
hydra:
  sweeper:
    params:
      encoder: one_in_one_out,four_in_one_out,unet_skip,all
mlflow:
  experiment: supplementary_temporal
