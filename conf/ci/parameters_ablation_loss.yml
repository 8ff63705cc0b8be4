# CI profile (`--env ci`): Table 8 on Set01 with CT: MHOE beside MSE (the train run, reused; 400 epochs, globals.yml).
ablation_loss:
  progress: false
  grid:
    set: [Set01]
    transform: [true]
