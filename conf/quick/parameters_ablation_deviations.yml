# Light profile (`--env quick`): the same grid with fewer epochs.
ablation_deviations:
  epochs: 2000
