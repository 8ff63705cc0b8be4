# CI profile (`--env ci`): the beyond pipeline on the two ci sets (globals.yml here): XS over two seeds with and
# without CT at 400 epochs (the seed-0 runs with CT are train's, reused), the recipe (M, one seed, 2000 synthetic
# pairs, 20 epochs), XS data-rich (2 epochs) and the baselines on both_dev.
beyond_seeds:
  progress: false
  grid:
    arch: [XS]
    seed: [0, 1]
beyond_recipe:
  epochs: 20
  progress: false
  augment: {samples: 2000}
  grid:
    seed: [0]
beyond_data_rich:
  epochs: 2
  progress: false
  grid:
    arch: [XS]
beyond:
  data_rich_arch: XS
  bootstrap: {draws: 500}
  baselines:
    modes: [both_dev]
