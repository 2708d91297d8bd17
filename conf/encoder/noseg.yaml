# No segmentation loss (Table 1, "No segmentation").
name: noseg
segmentation: false
