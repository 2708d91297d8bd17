# A control, not in the paper: RL reads the `all` encoder's affordance heads (lateral distance,
# rotation, light presence / state / distance, in-intersection), the 9 values of the explicit
# oracle, as CAL drives from explicit affordances; the obstacle entry always says none ahead
# (no head predicts it). Beside `all` (the features), it tells reading the features apart from
# what they hold. `name: all`: it is the `all` encoder, trained once for both.
name: all
rl_torso: predicted
