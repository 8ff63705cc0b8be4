# Light profile (`--env quick`): the same grid with 500 epochs (15 XL runs fit in about 10 minutes on 2 cores).
ablation_deviations:
  epochs: 500
