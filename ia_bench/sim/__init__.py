"""The urban driving world: towns, lanes, lights, traffic, pedestrians, the ego and its autopilot."""

# The world's behaviour, versioned: bump it with any change that alters what the world does
# for a given config (who yields to whom, how the autopilot drives; not how fast it runs).
# It keys the cache entries that the world makes (datasets, agents, evaluations), so that
# numbers are never read back from what older behaviour produced.
# 2: crossing pedestrians walking in block from APPROACH_MARGIN outside a driver's band.
BEHAVIOUR_VERSION = 2
