# Table 11: the linear perceptron (4 -> 2) with and without CT, beside M. The paper ran it on CraneIntenseye only:
# here on the five OSI sets.
ablation_perceptron:
  epochs: ${globals:epochs}
  grid:
    set: ${globals:sets}
    arch: [linear, M]
    transform: [true, false]
  tables:
    table11:
      kind: grid
      title: "Table 11: linear perceptron, with (true) and without (false) CT (paper: CRI only)"
      col: transform
      where: {arch: linear}
      paper: "table11_linear_perceptron_on_CRI.{set}.{transform}"
      paper_names: {transform: {true: w_CT, false: wo_CT}}
    table11_vs_m:
      kind: grid
      title: "Linear perceptron vs M, with CT"
      where: {transform: true}
