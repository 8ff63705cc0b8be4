# CI profile (`--env ci`): Table 11 on Set01 with CT: the linear perceptron beside M (reused; 400 epochs, globals.yml).
ablation_perceptron:
  progress: false
  grid:
    set: [Set01]
    transform: [true]
