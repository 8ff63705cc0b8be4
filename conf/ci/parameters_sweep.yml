# CI profile (`--env ci`): one two-trial round of the XS and M studies, its own storage.
sweep:
  studies: [XS, M]
  n_trials: 2
  epochs: 100
  parallel_trials: 2
  storage: data/06_models/sweep/ci.journal
