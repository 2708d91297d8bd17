# The paper's train and test town: the largest, multi-lane, US lights (far side).
name: town05
rows: 4
cols: 5
block_length: 100.0
block_jitter: 15.0
lanes_per_direction: 2
light_placement: us
layout_seed: 5
