# CI profile (`--env ci`): two cells of Table 6 (XS on proj_dev and no_dev, Set01), 400 epochs (globals.yml here).
ablation_deviations:
  progress: false
  grid:
    set: [Set01]
    mode: [proj_dev, no_dev]
    arch: [XS]
