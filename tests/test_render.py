"""Preview frames: the drawn prism is the simulated one."""

from __future__ import annotations

import numpy as np
import pandas as pd

from overproj_pipeline.core.geometry import Camera, distort, project
from overproj_pipeline.core.simulation import project_poses
from overproj_pipeline.reporting.render import prism_corners, render_frame
from tests.helpers.small_set import CAMERA

OBJ = {"width": 2.0, "height": 2.5, "length": 1.0}


def test_prism_corners_span_the_simulated_box():
    poses = pd.DataFrame({"x": [0.5], "y": [-4.25], "z": [30.0], "rot_deg": [7.0]})
    row = pd.concat([poses, project_poses(CAMERA, OBJ, poses)], axis=1).iloc[0]
    camera = Camera.from_config(CAMERA)
    px = distort(camera, project(camera, prism_corners(OBJ, row)))[0]
    np.testing.assert_allclose(
        [px[:, 0].min(), px[:4, 1].min(), px[:, 0].max(), px[4:, 1].max()],
        [row.x_l, row.y_t, row.x_r, row.y_b],
        atol=1e-9,
    )
    image = render_frame(CAMERA, OBJ, row)
    assert image.shape == (720, 1280, 3) and image.dtype == np.uint8
    x, y = int(round(row.proj_x)), int(round(row.proj_y))
    assert tuple(image[y, x]) == (0, 0, 255)  # the projection marker is drawn at the target
