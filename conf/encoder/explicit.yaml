# An oracle control, not in the paper: no encoder, RL reads the ground-truth affordances
# (lateral distance, rotation, light state / distance, in-intersection, obstacle distance) that
# the supervised heads learn to predict. Where it learns and `all` does not, the features are
# the limit; where neither does, the RL phase is.
name: explicit
rl_torso: explicit
