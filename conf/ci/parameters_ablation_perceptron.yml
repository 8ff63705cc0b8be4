# CI profile (`--env ci`): Table 11 on Set01 with CT: the linear perceptron beside M (reused).
ablation_perceptron:
  epochs: 400
  progress: false
  grid:
    set: [Set01]
    transform: [true]
