# @package _global_
# Table 2, row "steer9": reward=full, actions=steer9.
defaults:
  - override /reward: full
  - override /actions: steer9
