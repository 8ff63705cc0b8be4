"""overproj_pipeline: OverProjNet (ground projection of overhead loads from 2D boxes) as a Kedro project."""

from overproj_pipeline.cpu import set_wait_policy

set_wait_policy()  # before anything imports torch: see overproj_pipeline.cpu
