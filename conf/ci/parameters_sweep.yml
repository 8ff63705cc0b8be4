# CI profile (`--env ci`): one two-trial round of the XS and M studies, its own storage, no pruning (two trials
# of one round would only prune each other) and no confirmation.
sweep:
  studies: [XS, M]
  n_trials: 2
  epochs: 100
  parallel_trials: 2
  confirm: {seeds: []}
  storage: data/06_models/sweep/ci.journal
  pruning:
    pruner: none
    report_every: 10
