# Beyond the paper (`kedro run --pipelines=beyond`): how close OverProjNet gets to the limit of a set.
# Three experiments on the generic pipeline (their runs are MLflow child runs tagged experiment=beyond_seeds /
# beyond_recipe / beyond_data_rich; runs already trained by `train` or the ablations with the same key are reused, not retrained):
# the Table 4 grid over five seeds, with and without CT (XL is left out: at 5000 epochs its 50 runs would take
# about 4 hours on 2 cores) ...
beyond_seeds:
  epochs: ${globals:epochs}
  progress: false
  grid:
    set: ${globals:sets}
    arch: [XS, S, M, L]
    transform: [true, false]
    seed: [0, 1, 2, 3, 4]

# ... the recipe: the paper's 298 labels plus 20000 synthetic pairs from a camera and object size fitted to those
# labels alone (overproj_pipeline.fitting.synthetic), M with CT over five seeds, averaged per set (beyond.recipe) ...
beyond_recipe:
  epochs: 60
  progress: false
  augment: {method: fitted_camera, samples: 20000, seed: 0}
  grid:
    set: ${globals:sets}
    arch: [M]
    transform: [true]
    seed: [0, 1, 2, 3, 4]

# ... and the data-rich ceiling: every visible pose outside val/test (`train+unused`, about 240x the paper's
# labels) trains each architecture; 50 epochs of 73k poses are about 2.4x the optimiser steps of 5000 epochs of 298.
beyond_data_rich:
  epochs: 50
  training_split: train+unused
  progress: false
  grid:
    set: ${globals:sets}
    arch: [XS, S, M, L]
    transform: [true]
    seed: [0]

beyond:
  mode: both_dev                 # the deviation mode of the limit table
  data_rich_arch: M              # the data-rich column of the limit table (every architecture is in its own table)
  bootstrap: {draws: 2000, seed: 0, level: 0.95}
  # The recipe: the mean prediction of the beyond_recipe runs of a set (M x 5 seeds). A fixed rule: no member is
  # chosen by its test score.
  recipe:
    name: "M x 5 seeds trained on the 298 labels plus 20000 synthetic pairs from a camera fitted to them, averaged"
    where: {transform: true}
  # For comparison, the seed ensemble of the paper's own training: every beyond_seeds run with CT of the set.
  ensemble:
    name: "XS, S, M and L x 5 seeds on the paper's labels, averaged"
    where: {transform: true}
  baselines:
    methods: [oracle, fitted_camera]
    modes: [both_dev, no_dev, bbox_dev, proj_dev]
    fit_seed: 0                  # the camera fit's seed; as beyond_recipe's augment.seed, one fit per set serves both
