# Hyperparameter sweep (paper Table 3): one Optuna study per preset key, objective = best validation accuracy on
# `set` (test data never used). `kedro run --pipelines=sweep`; extra workers on the same storage: see docs/results.md (sweep).
sweep:
  set: Set01                   # the paper swept on OSI Set01
  mode: both_dev
  transform: true
  training_split: train
  seed: 0                      # training seed of every trial (initialisation, shuffling)
  studies: [XS, S, M, L, XL, M/mhoe, linear]
  epochs: ${globals:epochs}    # every trial trains the final training's horizon (5000, as the paper's trials)
  n_trials: 96                 # budget per study (all workers together; retried stale trials not counted)
  parallel_trials: 24          # trials asked at once; those with the same batch size and scheduler train as one stack
  budgets:                     # studies whose budget differs (docs/results.md#the-budget: times on 2 cores)
    L: {n_trials: 48, parallel_trials: 12}
    XL: {n_trials: 16, parallel_trials: 8}
  confirm:                     # the top_k trials trained again with these seeds; the best mean validation accuracy wins
    top_k: 4
    seeds: [1, 2]
  storage: null                # null: journal file data/06_models/sweep/optuna.journal; or an Optuna storage URL,
                               # e.g. sqlite:///data/06_models/sweep/optuna.db, postgresql+pg8000://user@host/db
  study_prefix: ""             # study names are <study_prefix><study>, e.g. "M/mhoe"
  worker: 0                    # give each extra worker its own number (its sampler seed differs)
  threads: 1                   # torch threads of this worker (one worker per core)
  heartbeat_seconds: 30        # a worker stamps its running trials this often
  grace_seconds: 300           # a RUNNING trial of another host without a heartbeat for this long is failed
  max_retries: 2               # a failed stale trial's parameters are queued again at most this often
  pruning:
    pruner: hyperband          # hyperband | successive_halving | median | none
    report_every: 50           # epochs between reports of a trial's best validation accuracy so far
    min_epochs: 250            # hyperband / successive_halving: first rung (rungs at 250, 750, 2250 epochs)
    reduction_factor: 3
    startup_trials: 5          # median: finished trials before any pruning
    warmup_epochs: 500         # median: epochs of a trial before it may be pruned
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
