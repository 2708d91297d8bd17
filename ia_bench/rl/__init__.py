"""The RL phase: Rainbow-IQN Ape-X on the frozen encoder's features (or, for the paper's
Figure 7 baselines, on pixels with a torso trained by RL)."""
