# Four frames in, one mask out (supplementary).
name: four_in_one_out
masks_out: 1
