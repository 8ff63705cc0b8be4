# Table 9 (M with and without BatchNorm) and Table 10 (M with dropout p = 0, 0.10, 0.25, 0.50), each with and
# without CT. The paper ran them on CraneIntenseye only: here on the five OSI sets.
ablation_regularization:
  epochs: ${globals:epochs}
  grid:
    - {set: "${globals:sets}", arch: [M], transform: [true, false], batch_norm: [false, true]}
    - {set: "${globals:sets}", arch: [M], transform: [true, false], dropout: [0.1, 0.25, 0.5]}
  tables:
    table9_ct:
      kind: grid
      title: "Table 9: M without / with BatchNorm, with CT (paper: CRI only)"
      col: batch_norm
      where: {transform: true, dropout: 0.0}
      paper: "table9_batchnorm_M_on_CRI.{batch_norm}.{set}.w_CT"
      paper_names: {batch_norm: {false: without_bn, true: with_bn}}
    table9_no_ct:
      kind: grid
      title: "Table 9: M without / with BatchNorm, without CT (paper: CRI only)"
      col: batch_norm
      where: {transform: false, dropout: 0.0}
      paper: "table9_batchnorm_M_on_CRI.{batch_norm}.{set}.wo_CT"
      paper_names: {batch_norm: {false: without_bn, true: with_bn}}
    table10_ct:
      kind: grid
      title: "Table 10: M with dropout p, with CT (paper: CRI only)"
      col: dropout
      where: {transform: true, batch_norm: false}
      paper: "table10_dropout_M_on_CRI.{dropout}.{set}.w_CT"
      paper_names: {dropout: {0.0: "0.0", 0.1: "0.10", 0.25: "0.25", 0.5: "0.50"}}
    table10_no_ct:
      kind: grid
      title: "Table 10: M with dropout p, without CT (paper: CRI only)"
      col: dropout
      where: {transform: false, batch_norm: false}
      paper: "table10_dropout_M_on_CRI.{dropout}.{set}.wo_CT"
      paper_names: {dropout: {0.0: "0.0", 0.1: "0.10", 0.25: "0.25", 0.5: "0.50"}}
