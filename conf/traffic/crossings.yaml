# The default traffic, with the evaluation protocol's pedestrians crossing ahead six times as
# often and a little nearer (every 3-5 s, 22-32 m ahead; the protocol's: 20-30 s, 25-40 m).
# In evaluation mode (`dataset.world_mode=eval`) it is the obstacle probe's data: in the
# training world the autopilot meets obstacles almost only when queueing at a light, so a
# queue ahead can be read off the light (ia_bench/affordance/probes.py).
vehicles: 50
pedestrians: 40
desired_speed_kmh: 40.0
eval_pedestrian_interval_s: [3.0, 5.0]
eval_pedestrian_ahead_m: [22.0, 32.0]
