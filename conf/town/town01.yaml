# EU town, single lane: for the CARLA-benchmark-style suites.
name: town01
rows: 4
cols: 4
block_length: 90.0
block_jitter: 10.0
lanes_per_direction: 1
light_placement: eu
layout_seed: 1
