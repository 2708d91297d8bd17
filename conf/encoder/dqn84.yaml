# Figure 7: no supervised phase. RL trains DQN's network (Mnih et al. 2015) from scratch on the
# 4 frames in grayscale at 84x84; the replay stores those frames.
name: dqn84
rl_torso: dqn84
