# Figure 7: Inters. over training for frozen encoders (implicit affordances) and for encoders
# trained by RL alone from pixels (DQN at 84x84, DQN at full size, ResNet-18), every snapshot
# evaluated (curve_inters_pct):
#   python -m ia_bench -m --config-dir sweeps --config-name figure7_curves [scale=mini]
defaults:
  - config
  - _self_
hydra:
  sweeper:
    params:
      encoder: all,notl,noseg,random,dqn84,dqn,resnet_scratch
evaluate:
  curves: true
mlflow:
  experiment: figure7_curves
