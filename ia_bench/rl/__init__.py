"""The RL phase: Rainbow-IQN Ape-X on the frozen encoder's features."""
