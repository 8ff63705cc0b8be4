# Light profile (`--env quick`): 2000 epochs for every grid that trains the paper's epochs (train, ablation_loss,
# ablation_regularization, ablation_perceptron, beyond_seeds); ablation_deviations, ablation_coord_transform and the
# beyond recipe and data-rich runs set their own (parameters_ablation_*.yml, parameters_beyond.yml here).
epochs: 2000
