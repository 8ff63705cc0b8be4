# Light profile of `beyond`: beyond_seeds at the quick profile's 2000 epochs (globals.yml; its seed-0 runs with CT
# are the quick train runs, reused), a recipe of 5000 synthetic pairs x 20 epochs and a data-rich ceiling of 5 epochs.
beyond_data_rich:
  epochs: 5
beyond_recipe:
  epochs: 20
  augment: {samples: 5000}
