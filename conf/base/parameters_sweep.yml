# Hyperparameter sweep (paper Table 3): one Optuna study per preset key, objective = best validation accuracy on
# `set` (test data never used). `kedro run --pipelines=sweep`; extra workers on the same storage: see docs/results.md (sweep).
sweep:
  set: Set01                   # the paper swept on OSI Set01
  mode: both_dev
  transform: true
  training_split: train
  seed: 0                      # training seed of every trial (initialisation, shuffling)
  studies: [XS, S, M, L, XL, M/mhoe, linear]
  n_trials: 60                 # budget per study (all workers together; retried stale trials not counted)
  epochs: 500                  # per trial (the paper: up to 5000)
  parallel_trials: 16          # trials asked at once; those with the same batch size and scheduler train as one stack
  storage: null                # null: journal file data/06_models/sweep/optuna.journal; or an Optuna storage URL,
                               # e.g. sqlite:///data/06_models/sweep/optuna.db, postgresql+pg8000://user@host/db
  study_prefix: ""             # study names are <study_prefix><study>, e.g. "M/mhoe"
  worker: 0                    # give each extra worker its own number (its sampler seed differs)
  threads: 1                   # torch threads of this worker (one worker per core)
  heartbeat_seconds: 30        # a worker stamps its running trials this often
  grace_seconds: 300           # a RUNNING trial of another host without a heartbeat for this long is failed
  max_retries: 2               # a failed stale trial's parameters are queued again at most this often
  pruning:
    enabled: true              # median pruner on the per-epoch validation accuracy
    startup_trials: 5          # finished trials before any pruning
    warmup_epochs: 50          # epochs of a trial before it may be pruned
  sampler:                     # TPE, reseeded every round from seed, worker and the study's trial count
    seed: 0
    startup_trials: 10
    multivariate: true
  search_space:                # paper Table 3's search ranges; log-uniform where a range spans decades
    batch_size: {choices: [8, 16, 32, 64, 128]}
    lr: {low: 4.54e-5, high: 1.73e-2, log: true}
    scheduler: {choices: [time_based_decay, reduce_on_plateau, one_cycle_momentum]}  # TBDS, RPS, OCS
    eps: {low: 1.83e-12, high: 6.91e-8, log: true}
    weight_decay: {low: 3.06e-7, high: 4.54e-5, log: true}
