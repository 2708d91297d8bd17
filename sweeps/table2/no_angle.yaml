# @package _global_
# Table 2, row "no_angle": reward=no_angle, actions=steer27.
defaults:
  - override /reward: no_angle
  - override /actions: steer27
