# Frozen random weights, no supervised training (Table 1, "Random").
name: random
train: false
