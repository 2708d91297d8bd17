# Table 3: generalisation to unseen towns. The `all` agent trained in town05 alone, and in three
# towns at once (town02, EU lights; town04 and town05, US: the paper's multi-town setting, 3
# actors per town and the larger replay), each evaluated on the unseen EU and the unseen US
# town's suites. The rows are the `table3` group beside this file; each agent is trained once
# and evaluated twice (the evaluation suite is not part of its cache key):
#   python -m ia_bench -m --config-dir sweeps --config-name table3_generalisation [scale=mini]
defaults:
  - config
  - _self_
hydra:
  sweeper:
    params:
      +table3: only_town05,multi_town
      evaluate.suite: unseen_eu,unseen_us
evaluate:
  highway: false  # Table 3 reports Inters. only
mlflow:
  experiment: table3_generalisation
