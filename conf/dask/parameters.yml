# `--env dask`: every experiment trains its stacks as tasks on Dask distributed (see README, "Grids on Dask
# distributed"), at the paper's 5000 epochs. Without scheduler_address each `kedro run` starts a LocalCluster of one
# single-threaded worker process per core; with it, the run joins that cluster (`dask scheduler` + `dask worker`).
# For the quick profile on Dask: `--env quick --params "train.runner=dask"`.
train: &dask
  runner: dask
  dask:
    scheduler_address: null   # e.g. tcp://10.0.0.5:8786
    workers: null             # LocalCluster workers (null: one per core)
    retries: 2                # tries again a task that raised; a lost worker's task is rescheduled by Dask
ablation_deviations: *dask
ablation_coord_transform: *dask
ablation_loss: *dask
ablation_perceptron: *dask
ablation_regularization: *dask
