# @package _global_
# Table 3, row "Multi town": the encoder's data and the RL phase in one EU and two US towns.
train_towns: [town02, town04, town05]
dataset:
  towns: [town05, town02, town04]
