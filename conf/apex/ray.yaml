# One Ray actor per Ape-X actor (one CPU each); the learner trains in the job's process while
# they play. ray_address: null starts a local Ray; "auto" or "ray://head:10001" joins a cluster.
backend: ray
actors: 3  # per training town (the paper: 3 in one town, 9 over three)
envs_per_actor: 1
local_buffer: 1000
sync_every: 400
synchronised: true
lag: 800
ray_address: null
actor_threads: 1  # (the process backend's)
