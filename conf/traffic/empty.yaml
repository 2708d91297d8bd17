# No background agents: the RL learning check (lane following on town04's highway loop).
vehicles: 0
pedestrians: 0
desired_speed_kmh: 40.0
