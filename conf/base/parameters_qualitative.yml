# Qualitative figures (paper Figs. 18 and 21) from the stored predictions of `train` (no retraining):
# data/08_reporting/qualitative/figures/fig18_<set>.png (random test frames, one circle per architecture) and
# fig21_<set>.png (the largest errors of the set's best architecture by test accuracy).
qualitative:
  # Which runs of train.results: one value or a list per run axis; null leaves an axis unfiltered. Must leave
  # one run per (set, arch).
  where: {mode: both_dev, transform: true, seed: 0, loss: mse, batch_norm: false, dropout: 0.0}
  random_frames: 3   # Fig. 18: test samples per set, common to all architectures (1-8)
  worst_frames: 3    # Fig. 21: largest-error samples per set (1-8)
  seed: 0            # seeds the choice of the random frames
  # [width, height] of a set's images where simulate.sets has no camera for it (annotation sets, e.g. CRI_Set01).
  image_sizes: {}
