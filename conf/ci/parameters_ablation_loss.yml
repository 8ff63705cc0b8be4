# CI profile (`--env ci`): Table 8 on Set01 with CT: MHOE beside MSE (the train run, reused).
ablation_loss:
  epochs: 400
  progress: false
  grid:
    set: [Set01]
    transform: [true]
