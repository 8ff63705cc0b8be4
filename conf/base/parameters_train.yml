# The Table 4 experiment: five OverheadSimIntenseye sets x XS-XL, both_dev, with the coordinate transform.
# Axes of `grid` form a Cartesian product (a list of such mappings is their union); an axis left out takes its
# default (mode: [both_dev], transform: [true], loss: [mse], batch_norm: [false], dropout: [0.0], seed: [0]).
# The set list and the paper's 5000 epochs are globals (conf/base/globals.yml), shared by every grid.
train:
  epochs: ${globals:epochs}
  training_split: train          # or train+unused: every pose outside val/test (data-rich ceiling)
  max_stack: 64                  # most runs trained together in one stack
  progress: true
  history_stride: 10             # validation history logged to MLflow every N epochs
  reuse: true                    # false: train every run again, even those already trained
  champions: true                # each set's best run with its danger zones: models:/overproj-<set>@champion
  grid:
    set: ${globals:sets}
    arch: [XS, S, M, L, XL]
    transform: [true]
    loss: [mse]
    batch_norm: [false]
    dropout: [0.0]
    seed: [0]
  overrides: {}                  # hyperparameters applied to every run, e.g. {lr: 1.0e-3}
  tables:
    table4:
      kind: grid
      title: "Table 4: test accuracy, mean and max pixel error (both_dev, with CT)"
      paper: table4_main_both_dev_with_ct
    table5:
      kind: best_arch
      title: "Table 5: best architecture per set, mean pixel error and mean metric error (m)"
      paper: table5_best_arch_metric_error_m
      metrics: [acc, ME, MME, MME_ref]
