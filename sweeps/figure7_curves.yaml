# Figure 7: Inters. over training for frozen encoders (implicit affordances) and for encoders
# trained by RL alone from pixels (DQN at 84x84, DQN at full size, ResNet-18), the bag at every
# eighth of the training evaluated (curve_inters_pct, over actor steps and over hours of training:
# the encoder's supervised phase, then RL):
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
  curve_at: [0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0]  # 8 points: a stopped agent's 10 episodes a point take ~4 min
mlflow:
  experiment: figure7_curves
