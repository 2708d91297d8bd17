# Figure 7: no supervised phase. RL trains the paper's ResNet-18 encoder from random weights
# together with the rest of the network; the replay stores the frames.
name: resnet_scratch
rl_torso: resnet18
