# CI profile (`--env ci`): Tables 9 and 10 on Set01 with CT: BatchNorm and dropout 0.1 beside plain M (reused;
# 400 epochs, globals.yml here).
ablation_regularization:
  progress: false
  grid:
    - {set: [Set01], arch: [M], transform: [true], batch_norm: [false, true]}
    - {set: [Set01], arch: [M], transform: [true], dropout: [0.1]}
