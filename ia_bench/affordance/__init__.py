"""The supervised phase: the affordance dataset and the ResNet-18 encoder (heads and losses next)."""
