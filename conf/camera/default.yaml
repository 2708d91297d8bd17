# The camera (ia_bench.camera.spec.CameraSpec): 96x96, the mini scale's input.
resolution: 96
view_m: 64.0
frame_offsets: [-3, -2, -1, 0]
weathers: train
