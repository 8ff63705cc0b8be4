# Light profile of `beyond`: the quick train profile's 2000 epochs (its seed-0 runs with CT are reused), a recipe of
# 5000 synthetic pairs x 20 epochs and a data-rich ceiling of 5 epochs.
beyond_seeds:
  epochs: 2000
beyond_data_rich:
  epochs: 5
beyond_recipe:
  epochs: 20
  augment: {samples: 5000}
