# kedro-mlflow configuration: an embedded SQLite store in the project folder, no server needed.
server:
  mlflow_tracking_uri: sqlite:///mlflow.db
  mlflow_registry_uri: null
  credentials: null
  request_header_provider:
    type: null
    pass_context: false
    init_kwargs: {}

tracking:
  disable_tracking:
    disable_autologging: true
    pipelines: []
  experiment:
    name: overproj_pipeline
    create_experiment_kwargs:
      artifact_location: null
      tags: null
    restore_if_deleted: true
  run:
    id: null
    name: null
    nested: true
  params:
    dict_params:
      flatten: true
      recursive: true
      sep: "."
    long_params_strategy: truncate

ui:
  port: "5000"
  host: "127.0.0.1"
