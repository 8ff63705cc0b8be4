"""The pyfunc model as MLflow "models from code": MLflow runs this file to build the model it serves.

Logging the model by its code (rather than pickling an instance with cloudpickle) keeps the logged model free of
pickled Python objects; the weights and settings travel as artifacts (see :func:`overproj_pipeline.serving.log_model`).
"""

from mlflow.models import set_model

from overproj_pipeline.serving import OverProjPyfunc

set_model(OverProjPyfunc())
