# Generalisation test town (never trained on): irregular multi-lane US layout.
name: unseen_us
rows: 4
cols: 3
block_length: 100.0
block_jitter: 20.0
lanes_per_direction: 2
light_placement: us
removed_links: [[[1, 0], [1, 1]], [[2, 1], [3, 1]]]
layout_seed: 12
