# OverheadSimIntenseye simulation sets (paper Table 1; conventions in docs/pipelines.md).
# Add a camera of your own by adding an entry under `sets`.
simulate:
  seed: 2023
  # Deviation modes to write. Visibility is always judged in all four, so every mode shares the poses.
  modes: [no_dev, bbox_dev, proj_dev, both_dev]
  # Sets to generate (null: every set below).
  generate: null
  # Preview frames rendered per set under data/01_raw/OverheadSimIntenseye/<set>/previews/ (also MLflow artifacts).
  preview_frames: 4
  sets:
    Set01:
      camera: {hfov_deg: 60.0, width: 1280, height: 720, k1: -0.05, k2: 0.0, position: [-5.0, -8.0, 0.0], roll_deg: 0.0, pitch_deg: -10.0, yaw_deg: -15.0}
      object: {width: 2.0, height: 2.5, length: 1.0}
      grid: {x: {min: -40.0, max: 40.0, step: 0.5}, height: {min: 1.25, max: 10.0, step: 0.5}, z: {min: 20.0, max: 50.0, count: 50}, rot_deg: {min: -10.0, max: 10.0}}
      sigma: {bbox: 1.0, proj: 1.0}
      split: {train: 0.004, val: 0.01, test: 0.01}
    Set02:
      camera: {hfov_deg: 120.0, width: 1920, height: 1080, k1: -0.05, k2: 0.01, position: [-5.0, -8.0, 0.0], roll_deg: 0.0, pitch_deg: -10.0, yaw_deg: -15.0}
      object: {width: 2.0, height: 2.5, length: 1.0}
      grid: {x: {min: -40.0, max: 40.0, step: 0.5}, height: {min: 1.25, max: 10.0, step: 0.5}, z: {min: 20.0, max: 50.0, count: 25}, rot_deg: {min: -10.0, max: 10.0}}
      sigma: {bbox: 1.0, proj: 1.0}
      split: {train: 0.004, val: 0.01, test: 0.01}
    Set03:
      camera: {hfov_deg: 60.0, width: 1280, height: 720, k1: -0.05, k2: 0.0, position: [10.0, -12.0, 0.0], roll_deg: 5.0, pitch_deg: -15.0, yaw_deg: 20.0}
      object: {width: 1.0, height: 2.5, length: 5.0}
      grid: {x: {min: -40.0, max: 40.0, step: 0.5}, height: {min: 1.25, max: 10.0, step: 0.5}, z: {min: 20.0, max: 50.0, count: 50}, rot_deg: {min: -10.0, max: 10.0}}
      sigma: {bbox: 1.0, proj: 1.0}
      split: {train: 0.004, val: 0.01, test: 0.01}
    Set04:
      camera: {hfov_deg: 60.0, width: 1280, height: 720, k1: -0.05, k2: 0.0, position: [-5.0, -8.0, 0.0], roll_deg: 0.0, pitch_deg: -10.0, yaw_deg: -15.0}
      object: {width: 2.0, height: 2.5, length: 1.0}
      grid: {x: {min: -80.0, max: 80.0, step: 0.5}, height: {min: 1.25, max: 20.0, step: 0.5}, z: {min: 40.0, max: 70.0, count: 50}, rot_deg: {min: -30.0, max: 30.0}}
      sigma: {bbox: 1.0, proj: 1.0}
      split: {train: 0.00135, val: 0.0034, test: 0.0034}
    Set05:
      camera: {hfov_deg: 60.0, width: 1280, height: 720, k1: -0.05, k2: 0.0, position: [-5.0, -8.0, 0.0], roll_deg: 0.0, pitch_deg: -10.0, yaw_deg: -15.0}
      object: {width: 2.0, height: 2.5, length: 1.0}
      grid: {x: {min: -40.0, max: 40.0, step: 0.5}, height: {min: 1.25, max: 10.0, step: 0.5}, z: {min: 20.0, max: 50.0, count: 50}, rot_deg: {min: -10.0, max: 10.0}}
      sigma: {bbox: 2.0, proj: 2.0}
      split: {train: 0.004, val: 0.01, test: 0.01}
