# U-Net skip connections in the semantic decoder (supplementary).
name: unet_skip
skip: true
