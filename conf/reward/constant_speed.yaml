# @package world.reward
# Table 2's "constant desired speed": the speed term ignores red lights and obstacles.
adaptive_speed: false
angle_term: true
