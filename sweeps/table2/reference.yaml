# @package _global_
# Table 2, row "reference": reward=full, actions=steer27.
defaults:
  - override /reward: full
  - override /actions: steer27
