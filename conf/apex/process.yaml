# Each Ape-X actor in its own process while the learner trains in the job's: every core busy,
# and still deterministic for a seed (a round plays with weights one round staler than inline's).
backend: process
actors: 3  # per training town (the paper: 3 in one town, 9 over three)
envs_per_actor: 1
local_buffer: 1000
sync_every: 400
synchronised: true
lag: 800
ray_address: null
actor_threads: 1  # torch threads per actor process
