# Light profile (`--env quick`): the same grid with fewer epochs.
ablation_perceptron:
  epochs: 2000
