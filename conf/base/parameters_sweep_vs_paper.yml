# Does the sweep beat the paper? Each study's best (chosen on validation only, `kedro run --pipelines=sweep`) and
# the paper's Table 3 preset, trained side by side on the same sets and seeds at the paper's epochs (both_dev, with
# CT); runs are reused by key (the preset's seed-0 runs are Table 4's). `kedro run --pipelines=sweep_vs_paper`.
sweep_vs_paper:
  epochs: ${globals:epochs}
  presets: [paper, sweep]
  grid:
    - {set: "${globals:sets}", arch: [XS, S, M, L, linear], seed: [0, 1, 2]}
    - {set: "${globals:sets}", arch: [M], loss: [mhoe], seed: [0, 1, 2]}
  tables:
    sweep_vs_paper:
      kind: sweep_vs_paper
      title: "sweep_vs_paper: the sweep's best against the paper's presets (test accuracy)"
