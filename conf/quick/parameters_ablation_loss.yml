# Light profile (`--env quick`): the same grid with fewer epochs.
ablation_loss:
  epochs: 2000
