# Table 8: M with MSE and with MHOE (mean 4th power), with and without CT. The paper ran it on CraneIntenseye only
# (not public): here on the five OSI sets, and on CRI too when its files are listed in annotation_sets.
ablation_loss:
  epochs: ${globals:epochs}
  grid:
    set: ${globals:sets}
    arch: [M]
    transform: [true, false]
    loss: [mse, mhoe]
  tables:
    table8_ct:
      kind: grid
      title: "Table 8: M, MSE vs MHOE, with CT (paper: CRI only)"
      col: loss
      where: {transform: true}
      paper: "table8_loss_M_on_CRI.{set}.{loss}_w_CT"
      paper_names: {loss: {mse: MSE, mhoe: MHOE}}
    table8_no_ct:
      kind: grid
      title: "Table 8: M, MSE vs MHOE, without CT (paper: CRI only)"
      col: loss
      where: {transform: false}
      paper: "table8_loss_M_on_CRI.{set}.{loss}_wo_CT"
      paper_names: {loss: {mse: MSE, mhoe: MHOE}}
