# Facts that many parameter blocks share, each written once here; parameter files read them as ${globals:<key>}.
# An env changes them in its own globals.yml (conf/quick, conf/ci): every block that reads one follows.
# `--params` sets parameters, not these: override the block's own key (e.g. --params train.epochs=3).

# The sets of every experiment grid: the five OverheadSimIntenseye (OSI) sets of the paper.
sets: [Set01, Set02, Set03, Set04, Set05]

# Training epochs of the paper's grids (train, the ablations, beyond_seeds).
epochs: 5000
