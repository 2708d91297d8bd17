# US town with a two-lane highway loop around it (the oscillation scenarios).
name: town04
rows: 3
cols: 4
block_length: 90.0
block_jitter: 10.0
lanes_per_direction: 1
light_placement: us
highway_loop: true
highway_lanes: 2
layout_seed: 4
