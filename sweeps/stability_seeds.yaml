# The stability study (supplementary): the Inters. mean and standard deviation over seeds at two
# points of training, for three encoders. The bags at both points (the paper: 10M and 20M steps)
# are evaluated (evaluate.curves at evaluate.curve_at), as each run's curve_inters_pct series:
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
  curve_at: [0.5, 1.0]
  curve_runs: ${evaluate.runs}  # as the table's rows: the point at the end is their evaluation, read from the cache
mlflow:
  experiment: stability_seeds
