# Figure 7: no supervised phase. RL trains DQN's convolutions from scratch on the 4 RGB frames
# at the camera's resolution (the paper's "simple upgrade of the DQN network which takes
# 288x288x3 images"); the replay stores the frames.
name: dqn
rl_torso: dqn
