# Table 7: the five OSI sets x XS-XL x all four deviation modes without the coordinate transform. The runs with CT
# are those of Tables 4 and 6 (reused from MLflow when those pipelines ran first), so CT and no-CT pair up.
ablation_coord_transform:
  epochs: ${globals:epochs}
  grid:
    set: ${globals:sets}
    mode: [both_dev, proj_dev, bbox_dev, no_dev]
    arch: [XS, S, M, L, XL]
    transform: [false, true]
  tables:
    table7_both_dev:
      kind: grid
      title: "Table 7: both deviations (both_dev), without CT"
      where: {mode: both_dev, transform: false}
      paper: table7_without_ct.both_dev
    table7_proj_dev:
      kind: grid
      title: "Table 7: no bbox deviation (proj_dev), without CT"
      where: {mode: proj_dev, transform: false}
      paper: "table7_without_ct.proj_dev_only (OSIG=0)"
    table7_bbox_dev:
      kind: grid
      title: "Table 7: no projection deviation (bbox_dev), without CT"
      where: {mode: bbox_dev, transform: false}
      paper: "table7_without_ct.bbox_dev_only (PSIG=0)"
    table7_no_dev:
      kind: grid
      title: "Table 7: no deviation (no_dev), without CT"
      where: {mode: no_dev, transform: false}
      paper: table7_without_ct.no_dev
    ct_effect_acc:
      kind: grid
      title: "Test accuracy with and without CT, per set (all modes and architectures pooled)"
      col: transform
      average: [mode, arch, seed]
      metrics: [acc]
  figures:  # Figures 12-15: test accuracy with CT minus without CT, over the pairs of runs that differ only in CT
    fig12_ct_overall:
      kind: ct_difference
      title: "Figure 12: effect of CT on test accuracy, all sets, modes and architectures"
    fig13_ct_by_arch:
      kind: ct_difference
      title: "Figure 13: effect of CT on test accuracy, per architecture"
      by: arch
    fig14_ct_by_set:
      kind: ct_difference
      title: "Figure 14: effect of CT on test accuracy, per set"
      by: set
    fig15_ct_by_mode:
      kind: ct_difference
      title: "Figure 15: effect of CT on test accuracy, per deviation mode"
      by: mode
