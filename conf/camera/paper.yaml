# The paper's input: 4 frames of 288x288 at the authors' released offsets (1 s, 0.2 s, 0.1 s ago, now).
resolution: 288
view_m: 64.0
frame_offsets: [-10, -2, -1, 0]
# Every weather, as the paper's Town05 training (see default.yaml).
weathers: all
