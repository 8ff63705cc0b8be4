# Danger zones over the whole grid (docs/zones.md, results/zones/): the five OSI sets x the four deviation modes x
# XS-XL with the coordinate transform, at the paper's epochs (2000 with --env quick, whose both_dev runs are the quick
# train runs, reused). The calibrate, zones and register nodes run after evaluate in every experiment; this one
# covers every mode. The champions are registered by `train` (its `champions: true`).
zones_grid:
  epochs: ${globals:epochs}
  grid:
    set: ${globals:sets}
    mode: [no_dev, bbox_dev, proj_dev, both_dev]
    arch: [XS, S, M, L, XL]
    transform: [true]
