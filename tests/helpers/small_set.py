"""A small simulated set (a few hundred poses) for tests that run the library in a subprocess."""

CAMERA = {  # Set01's camera (Table 1): the camera of the small set and of the geometry tests
    "hfov_deg": 60.0,
    "width": 1280,
    "height": 720,
    "k1": -0.05,
    "k2": 0.0,
    "position": [-5.0, -8.0, 0.0],
    "roll_deg": 0.0,
    "pitch_deg": -10.0,
    "yaw_deg": -15.0,
}

SMALL_SET = {
    "camera": dict(CAMERA),
    "object": {"width": 2.0, "height": 2.5, "length": 1.0},
    "grid": {
        "x": {"min": -40.0, "max": 40.0, "step": 2.0},
        "height": {"min": 1.25, "max": 10.0, "step": 1.0},
        "z": {"min": 20.0, "max": 50.0, "count": 8},
        "rot_deg": {"min": -10.0, "max": 10.0},
    },
    "sigma": {"bbox": 1.0, "proj": 1.0},
    "split": {"train": 0.5, "val": 0.2, "test": 0.3},
}
