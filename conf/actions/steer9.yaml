# 9 absolute steering values in [-0.6, 0.6] x {throttle 0, 0.5, 1, brake}: 36 actions.
name: steer9
steer_values: 9
max_steer: 0.6
derivative: false
