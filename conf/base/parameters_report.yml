# The report (`kedro run --pipelines=report`): the experiments it rebuilds from MLflow, in this order. It finds the
# runs of whichever profile trained them (every title names the profile and epochs); `profile` picks whose, and the
# grids are those of the report's own `--env`.
report:
  # the registry's experiments with report=True (src/overproj_pipeline/pipelines/experiment_registry.py), train first;
  # a list narrows it, e.g. --params "report.experiments=[train,ablation_loss]"
  experiments: ${experiments:report}
  qualitative: true            # embed the newest `qualitative` run's frames (Figures 18 and 21)
  sweep_and_throughput: true   # the newest `sweep` run's Table 3 and plots, the newest `throughput` run's Table 12
  results_folder: null         # e.g. results/paper_fidelity: its committed <experiment>.csv files replace MLflow's runs
  sweep_results: null          # e.g. results/sweep: the committed Table 3, sweep_vs_paper and plots replace MLflow's
  profile: auto                # whose runs: auto (this env's where it has runs of a grid, else the profile with the
                               # most runs), or an env: base, quick, ci ...
  epochs: null                 # only the runs of these epochs (null: any; auto prefers the grid's own)
  beyond: true                 # after Table 4: the newest `beyond` run's tables and plot (rows beyond the paper)
  # the report's sections in order, each a module of src/overproj_pipeline/reporting/sections/ (its `build`):
  # first_experiment is the first of `experiments` (train: Tables 4 and 5), beyond extends it, experiments the rest
  sections: [header, sets_and_presets, first_experiment, beyond, experiments, sweep_and_throughput, conclusions,
             qualitative]
