"""ia_bench: implicit-affordances RL for urban driving (Toromanoff et al., CVPR 2020) on highway-env.

Importing the package registers the Gymnasium env ``ia_bench/UrbanDriving-v0``, and lets idle
OpenMP threads sleep rather than spin (``OMP_WAIT_POLICY=PASSIVE`` unless set already; read
when torch loads, so ``import ia_bench`` first): beside another job on 2 cores, a 2-thread
learner's spinning threads took it from 13.9 to 6.5 updates/s (measured, AVX2 EPYC).
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import gymnasium  # after the OpenMP policy, which must be set before anything loads torch

ENV_ID = "ia_bench/UrbanDriving-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="ia_bench.env:UrbanDrivingEnv", max_episode_steps=None)
