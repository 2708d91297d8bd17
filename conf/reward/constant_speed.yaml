# @package world.reward
# Table 2's "constant desired speed": the speed term ignores red lights and obstacles (the
# curves' cap, world.reward.curve_speed, still applies: the ablation is about what the encoder sees).
adaptive_speed: false
