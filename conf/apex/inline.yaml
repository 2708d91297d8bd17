# Every actor in the job's process, in turn: deterministic for a seed (the CPU default).
backend: inline
actors: 3  # per training town (the paper: 3 in one town, 9 over three)
envs_per_actor: 1
local_buffer: 1000
sync_every: 400
synchronised: true
lag: 800
ray_address: null
actor_threads: 1  # (the process backend's)
