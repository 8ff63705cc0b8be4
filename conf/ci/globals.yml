# CI profile (`--env ci`): two sets (Set01 and the hard Set03, also the sets simulated) and 400 epochs for every grid
# that trains the paper's epochs. The ablations narrow their grids to Set01 (parameters_ablation_*.yml here).
sets: [Set01, Set03]
epochs: 400
