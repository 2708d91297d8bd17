# One frame in, one mask out (supplementary).
name: one_in_one_out
frames_in: 1
masks_out: 1
