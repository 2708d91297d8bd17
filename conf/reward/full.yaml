# @package world.reward
# The paper's reward: adaptive desired speed, position and rotation terms.
adaptive_speed: true
angle_term: true
