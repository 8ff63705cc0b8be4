# Light profile (`--env quick`): a small budget, its own storage (studies of other settings never mix).
sweep:
  n_trials: 8
  epochs: 40
  parallel_trials: 8
  storage: data/06_models/sweep/quick.journal
  pruning:
    startup_trials: 3
    warmup_epochs: 10
  sampler:
    startup_trials: 4
