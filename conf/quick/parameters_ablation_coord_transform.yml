# Light profile (`--env quick`): the same grid with fewer epochs.
ablation_coord_transform:
  epochs: 2000
