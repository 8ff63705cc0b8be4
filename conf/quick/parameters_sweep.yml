# Light profile (`--env quick`): a small budget (two rounds of 8 trials per study, the second one by TPE), its own
# storage, so studies of other settings never mix.
sweep:
  n_trials: 16
  epochs: 50
  parallel_trials: 8
  storage: data/06_models/sweep/quick.journal
  pruning:
    startup_trials: 3
    warmup_epochs: 10
  sampler:
    startup_trials: 4
