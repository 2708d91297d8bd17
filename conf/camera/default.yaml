# The camera (ia_bench.camera.spec.CameraSpec): 96x96, the mini scale's input.
resolution: 96
view_m: 64.0
frame_offsets: [-3, -2, -1, 0]
# The paper's own Town05 benchmark (Tables 1-2) trains under every weather and tests under changing
# weather (its supplementary: "all our training were done under all possible weather conditions");
# `train` is the CARLA benchmark's split, the test weathers (night, dusk, fog, low sun) held out.
weathers: all
