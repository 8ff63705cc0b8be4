# `--env dask`: every experiment (src/overproj_pipeline/pipelines/experiment_registry.py, beyond's three included) trains
# its stacks as tasks on Dask distributed (see docs/distributed.md), at the paper's 5000 epochs.
# Without dask.scheduler_address each `kedro run` starts a LocalCluster of one single-threaded worker process per
# core; with it, the run joins that cluster (`dask scheduler` + `dask worker`); the `dask` settings and their
# defaults are in conf/base/parameters.yml. For the quick profile on Dask: `--env quick --params runner=dask`
# (or `train.runner=dask` for train alone).
runner: dask
