# Light profile (`--env quick`): the same grid with fewer epochs.
ablation_regularization:
  epochs: 2000
