# CI profile (`--env ci`): two sets (Set01 and the hard Set03), a coarser depth grid, larger split shares, so that
# train / val / test keep a few hundred poses each; no preview frames.
simulate:
  generate: ${globals:sets}   # the ci sets (globals.yml here)
  preview_frames: 0
  sets:
    Set01:
      grid: {z: {count: 10}}
      split: {train: 0.02, val: 0.02, test: 0.03}
    Set03:
      grid: {z: {count: 10}}
      split: {train: 0.02, val: 0.02, test: 0.03}
