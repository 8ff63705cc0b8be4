# Light profile (`--env quick`): a small budget (two rounds of 8 trials per study, the second one by TPE) of
# 50-epoch trials, its own storage, so studies of other settings never mix.
sweep:
  n_trials: 16
  epochs: 50
  parallel_trials: 8
  budgets:
    L: {n_trials: 16, parallel_trials: 8}
    XL: {n_trials: 8, parallel_trials: 8}
  confirm: {top_k: 2, seeds: [1]}
  storage: data/06_models/sweep/quick.journal
  pruning:
    report_every: 5
    min_epochs: 10
    startup_trials: 3
    warmup_epochs: 10
  sampler:
    startup_trials: 4
