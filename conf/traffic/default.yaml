# Background agents (ia_bench.sim.spec.TrafficSpec): the paper's ~50 vehicles.
vehicles: 50
pedestrians: 40
desired_speed_kmh: 40.0
