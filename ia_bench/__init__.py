"""ia_bench: implicit-affordances RL for urban driving (Toromanoff et al., CVPR 2020) on highway-env.

Importing the package registers the Gymnasium env ``ia_bench/UrbanDriving-v0``.
"""

import gymnasium

ENV_ID = "ia_bench/UrbanDriving-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="ia_bench.env:UrbanDrivingEnv", max_episode_steps=None)
