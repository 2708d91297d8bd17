"""The supervised phase: affordance dataset (and, next, the encoder and its losses)."""
