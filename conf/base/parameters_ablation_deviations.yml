# Table 6: the five OSI sets x XS-XL with the coordinate transform, on data with less annotation noise:
# (a) no bbox deviation (proj_dev), (b) no projection deviation (bbox_dev), (c) no deviation (no_dev).
ablation_deviations:
  epochs: ${globals:epochs}
  grid:
    set: ${globals:sets}
    mode: [proj_dev, bbox_dev, no_dev]
    arch: [XS, S, M, L, XL]
    transform: [true]
  tables:
    table6a:
      kind: grid
      title: "Table 6a: no bbox deviation (proj_dev), with CT"
      where: {mode: proj_dev}
      paper: table6a_no_bbox_dev_with_ct
    table6b:
      kind: grid
      title: "Table 6b: no projection deviation (bbox_dev), with CT"
      where: {mode: bbox_dev}
      paper: table6b_no_proj_dev_with_ct
    table6c:
      kind: grid
      title: "Table 6c: no deviation (no_dev), with CT"
      where: {mode: no_dev}
      paper: table6c_no_dev_with_ct
