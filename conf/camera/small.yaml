# 64x64 for the smoke scale and quick tests.
resolution: 64
view_m: 64.0
frame_offsets: [-3, -2, -1, 0]
# Every weather, as the paper's Town05 training (see default.yaml).
weathers: all
