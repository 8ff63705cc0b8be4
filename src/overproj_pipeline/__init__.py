"""overproj_pipeline: OverProjNet (ground projection of overhead loads from 2D boxes) as a Kedro project."""

from overproj_pipeline.core.cpu import set_wait_policy
from overproj_pipeline.core.numerics import apply_startup

apply_startup()  # before anything imports torch: see overproj_pipeline.core.numerics
set_wait_policy()  # before anything imports torch: see overproj_pipeline.core.cpu
