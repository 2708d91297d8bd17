# The stability study (supplementary): the Inters. mean and standard deviation over seeds at two
# points of training, for three encoders. Every snapshot is evaluated (evaluate.curves), so both
# points (the paper: 10M and 20M steps) are in each run's curve_inters_pct series:
#   python -m ia_bench -m --config-dir sweeps --config-name stability_seeds [scale=mini]
defaults:
  - config
  - _self_
hydra:
  sweeper:
    params:
      encoder: notl,noseg,all
      seed: 1,2,3,4,5,6
evaluate:
  curves: true
mlflow:
  experiment: stability_seeds
