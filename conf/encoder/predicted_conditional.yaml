# The heads' control (`predicted`) with CAL's conditional affordances (Sauer et al. 2018): the
# lateral-distance and rotation heads give one pair per navigation command and the frame's
# command picks it, so that inside an intersection they can tell which connector the route
# takes, which the image alone does not (the unconditioned heads there do no better than each
# command's constant guess). Its own encoder: the `all` losses with that head.
name: all_conditional
conditional_lane: true
rl_torso: predicted
