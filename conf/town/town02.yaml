# Small EU town, single lane (lights at the stop line, near side).
name: town02
rows: 4
cols: 4
block_length: 80.0
block_jitter: 10.0
lanes_per_direction: 1
light_placement: eu
layout_seed: 2
