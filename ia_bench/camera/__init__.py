"""The camera: RGB and semantic labels rasterised from the same geometry (numpy + OpenCV)."""
