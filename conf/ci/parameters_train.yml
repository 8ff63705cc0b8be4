# CI profile (`--env ci`): Table 4 on the two ci sets x XS and M at 400 epochs (sets and epochs: globals.yml here;
# tests/regression compares every metric with its committed baseline).
train:
  progress: false
  grid:
    arch: [XS, M]
