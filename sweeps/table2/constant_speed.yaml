# @package _global_
# Table 2, row "constant_speed": reward=constant_speed, actions=steer27.
defaults:
  - override /reward: constant_speed
  - override /actions: steer27
