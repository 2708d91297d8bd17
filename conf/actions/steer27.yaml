# 27 absolute steering values in [-0.6, 0.6] x {throttle 0, 0.5, 1, brake}: 108 actions (the paper's best).
name: steer27
steer_values: 27
max_steer: 0.6
derivative: false
