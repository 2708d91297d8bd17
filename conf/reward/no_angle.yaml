# @package world.reward
# Table 2's "no angle reward": no rotation term.
angle_term: false
