# CI profile (`--env ci`): Table 7's both_dev cells of XS and M on Set01, without CT beside the train runs with CT
# (reused, same epochs: 400, globals.yml here).
ablation_coord_transform:
  progress: false
  grid:
    set: [Set01]
    mode: [both_dev]
    arch: [XS, M]
