# @package world.reward
# Table 2's "no angle reward": no rotation term.
adaptive_speed: true
angle_term: false
