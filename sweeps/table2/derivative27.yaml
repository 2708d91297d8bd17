# @package _global_
# Table 2, row "derivative27": reward=full, actions=derivative27.
defaults:
  - override /reward: full
  - override /actions: derivative27
