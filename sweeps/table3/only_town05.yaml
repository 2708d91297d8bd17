# @package _global_
# Table 3, row "Only Town05": the RL phase in town05 alone (the encoder's data as by default).
train_towns: [town05]
