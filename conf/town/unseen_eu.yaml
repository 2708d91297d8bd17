# Generalisation test town (never trained on): irregular EU layout with T-junctions.
name: unseen_eu
rows: 4
cols: 4
block_length: 80.0
block_jitter: 20.0
lanes_per_direction: 1
light_placement: eu
removed_links: [[[1, 1], [1, 2]], [[2, 2], [2, 3]]]
layout_seed: 11
