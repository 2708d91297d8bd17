# 27 steering *changes* in [-max_step, max_step] per tick, the steering kept in [-0.6, 0.6]: 108 actions.
name: derivative27
steer_values: 27
max_steer: 0.6
derivative: true
max_step: 0.1
