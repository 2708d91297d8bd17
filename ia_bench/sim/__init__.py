"""The urban driving world: towns, lanes, lights, traffic, pedestrians, the ego and its autopilot."""

# The world's behaviour, versioned: bump it with any change that alters what the world does
# for a given config (who yields to whom, how the autopilot drives; not how fast it runs).
# It keys the cache entries that the world makes (datasets, agents, evaluations), so that
# numbers are never read back from what older behaviour produced.
# 2: crossing pedestrians walking in block from APPROACH_MARGIN outside a driver's band.
# 3: a driver just inside a connector is a leader on the connectors that leave the same lane.
BEHAVIOUR_VERSION = 3
