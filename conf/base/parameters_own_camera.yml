# Your own camera (docs/own_camera.md): XS-XL on your annotation sets, apart from the paper's grids. Its outputs are
# data/0*/own_camera/, its MLflow child runs are tagged experiment=own_camera, and the report leaves it out. Name
# your set on the command line: --params "annotation_sets=[MyCam],own_camera.grid.set=[MyCam]" (MyCam below is the
# docs' example: a set that is not in annotation_sets is refused, naming the known sets). An annotation set has no
# deviation modes: leave `mode` at its default (its run names leave it out, e.g. XS-MyCam-s0; a grid giving it
# modes is refused).
own_camera:
  epochs: ${globals:epochs}
  training_split: train
  max_stack: 64
  progress: true
  history_stride: 10
  reuse: true
  champions: true               # each annotation set's best run with its danger zones: models:/overproj-<set>@champion
  grid:
    set: [MyCam]
    arch: [XS, S, M, L, XL]
  overrides: {}
  tables:
    accuracy:
      kind: grid
      title: "Own camera: test accuracy, mean and max pixel error per annotation set (with CT)"
    best_arch:
      kind: best_arch
      title: "Own camera: best architecture per annotation set, mean pixel error and mean metric error (m)"
      metrics: [acc, ME, MME]
