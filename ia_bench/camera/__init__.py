"""The camera: RGB and semantic labels rasterised from the same geometry (numpy + OpenCV)."""

# What the camera draws, versioned: bump it with any change that alters the images or labels
# rendered for a given config. It keys the cache entries made from rendered pixels (datasets,
# agents that read the camera and their evaluations, films), so that no encoder trains on, and no
# number is read back from, what an older camera drew. Before 2 it was in no key.
# 2: no vehicle paint within the sensor noise of the road's grey (two were: about a sixth
#    of the cars were labelled but all but invisible in the RGB).
RENDERING_VERSION = 2
