"""The served model's old import path, kept for models logged before the package had layers.

A logged model carries a ``pyfunc_model.py`` that MLflow runs to build it; models logged before 2026-12-17 import
``overproj_pipeline.serving.OverProjPyfunc`` there. In a process that already imported this package (a notebook, a
test, the throughput pipeline) that name must still resolve, so it is re-exported here from its home,
:mod:`overproj_pipeline.tracking.serving`. New models import it from there.
"""

from overproj_pipeline.tracking.serving import OverProjPyfunc

__all__ = ["OverProjPyfunc"]
