# CI profile (`--env ci`): Table 4 on two sets x XS and M, 400 epochs (tests/regression compares every metric with
# its committed baseline).
train:
  epochs: 400
  progress: false
  grid:
    set: [Set01, Set03]
    arch: [XS, M]
