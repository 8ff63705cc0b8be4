# Parameters shared by every pipeline.

# Optimiser presets per architecture (paper Table 3; linear perceptron and M with MHOE from the paper's text).
# one_cycle_momentum: the one-cycle lr with AdamW's beta1 cycled 0.95 -> 0.85 -> 0.95, as the reference trainer ran
# it (PyTorch's OneCycleLR default); `one_cycle` keeps beta1 at 0.9.
# A run of architecture A with loss L uses "A/L" if present, else "A".
hyperparameters:
  XS: {batch_size: 16, lr: 5.81e-3, scheduler: one_cycle_momentum, eps: 1.43e-10, weight_decay: 1.52e-5}
  S: {batch_size: 64, lr: 1.18e-2, scheduler: one_cycle_momentum, eps: 1.35e-8, weight_decay: 2.07e-5}
  M: {batch_size: 8, lr: 1.0e-3, scheduler: one_cycle_momentum, eps: 1.3e-10, weight_decay: 3.26e-7}
  L: {batch_size: 8, lr: 5.1e-3, scheduler: one_cycle_momentum, eps: 1.18e-9, weight_decay: 3.76e-5}
  XL: {batch_size: 8, lr: 3.86e-4, scheduler: one_cycle_momentum, eps: 7.14e-9, weight_decay: 2.66e-5}
  linear: {batch_size: 16, lr: 1.03e-4, scheduler: time_based_decay, eps: 9.05e-12, weight_decay: 5.59e-7}
  M/mhoe: {batch_size: 8, lr: 4.51e-4, scheduler: one_cycle_momentum, eps: 3.07e-11, weight_decay: 1.58e-6}

# Where train and every ablation take their hyperparameters: `paper` (the presets above) or `sweep` (the latest
# version of the best hyperparameters that `kedro run --pipelines=sweep` wrote for the grid's sets, one preset per
# study; a grid that needs a preset the sweep has not run is an error). The run keys follow the values: a switch retrains, not reuses.
hyperparameter_source: paper

# Sets read from the public JSON format in data/01_raw/annotations/<name>/coordinates_{train,val,test}.json
# (e.g. CraneIntenseye, available from the paper's authors on request, as CRI_Set01 and CRI_Set02).
annotation_sets: []

# How training and evaluation compute: `native` (this CPU's fastest kernels; numbers agree bit for bit only on the
# same kind of CPU) or `portable` (torch's default kernels, MKL's reproducible path, one thread: the same numbers on
# every x86-64 CPU, at a cost: docs/performance.md#portable-numerics). It takes effect before torch loads, so set it
# here or in an env (conf/ci sets portable), or with OVERPROJ_NUMERICS=portable; a portable run's key says so.
numerics: native

# Reuse runs already trained: a run whose key (spec, data hash, training code version) has a FINISHED MLflow run
# is not trained again (`--params reuse=false`, or `<experiment>.reuse: false`, trains every run).
reuse: true

# How every experiment trains its stacks: `local` (here, one after another) or `dask` (each stack a task on Dask
# distributed; `--env dask` sets it for every experiment). An experiment's own `runner:` and `dask:` keys win
# (`--params train.runner=dask`, `train.dask.scheduler_address=...`). Without scheduler_address a run starts a
# LocalCluster of `workers` single-threaded worker processes (null: one per core); with it, the run joins that
# cluster (`dask scheduler` + `dask worker`). A task that raised is tried again `retries` times; a lost worker's
# task is rescheduled by Dask.
runner: local
dask:
  scheduler_address: null   # e.g. tcp://10.0.0.5:8786, or tls://10.0.0.5:8786 with tls below
  workers: null             # LocalCluster workers (null: one per core)
  retries: 2
  # tls (not set: none): TLS to a scheduler on other machines, whose address is then tls://...; the PEM files of
  # the cluster's certificate authority and of this client's certificate and key, e.g.
  #   tls: {ca_file: conf/local/tls/ca.pem, cert: conf/local/tls/dask.pem, key: conf/local/tls/dask-key.pem}
  # A scheduler runs the code its clients send: see docs/distributed.md (Several machines) before starting one.

# Danger zones (docs/zones.md): after evaluate, every run gets a disc around each prediction that holds the true
# projection with probability `levels`, by split conformal prediction on its validation split alone; `bins` groups
# the boxes by height (Mondrian, edges from the training boxes), each group with its own radius (1: one radius).
# The alarm rule is measured with `alarm.workers` floor points per test sample, uniform within `spread_m` of its
# true landing point; a worker within `danger_m` of it is in danger.
zones:
  levels: [0.90, 0.95]
  bins: 3
  alarm: {danger_m: 1.0, spread_m: 3.0, workers: 20, seed: 0}
