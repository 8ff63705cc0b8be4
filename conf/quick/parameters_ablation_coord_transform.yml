# Light profile (`--env quick`): the same grid (200 runs, 40 of them XL) with 200 epochs, so that it fits in about
# 10 minutes on 2 cores from scratch. Its runs with CT are trained here too (the quick train and ablation_deviations
# runs have other epochs), so each pair differs in CT only.
ablation_coord_transform:
  epochs: 200
