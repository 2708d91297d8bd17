"""ia_bench: implicit-affordances RL for urban driving (Toromanoff et al., CVPR 2020) on highway-env."""
