# All I/O of the project. Dataset factories: one entry per kind of artefact, not per set.
# Datasets of overproj_pipeline.datasets write to a temporary file and rename it into place.

# --- simulate ---------------------------------------------------------------
"{set}.{mode}.poses":
  type: overproj_pipeline.datasets.ParquetDataset
  filepath: data/01_raw/OverheadSimIntenseye/{set}/{mode}/poses.parquet

"{set}.{mode}.coordinates_{split}":
  type: overproj_pipeline.datasets.JSONDataset
  filepath: data/01_raw/OverheadSimIntenseye/{set}/{mode}/coordinates_{split}.json

"{set}.previews":
  type: overproj_pipeline.datasets.ImageFolderDataset
  path: data/08_reporting/previews/{set}
  artifact_path: previews/{set}

"{set}.annotations":
  type: overproj_pipeline.datasets.CoordinatesDataset
  path: data/01_raw/annotations/{set}

paper_tables:
  type: overproj_pipeline.datasets.JSONDataset
  filepath: data/01_raw/paper_tables.json

# --- experiments (train and the ablations) -----------------------------------
"{experiment}.run_specs":
  type: overproj_pipeline.datasets.CSVDataset
  filepath: data/05_model_input/{experiment}/run_specs.csv

"{experiment}.results":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: results
  dataset:
    type: overproj_pipeline.datasets.CSVDataset
    filepath: data/07_model_output/{experiment}/results.csv

"{experiment}.table_{table}_md":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: tables
  dataset:
    type: overproj_pipeline.datasets.TextDataset
    filepath: data/08_reporting/{experiment}/{table}.md

"{experiment}.table_{table}":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: tables
  dataset:
    type: overproj_pipeline.datasets.CSVDataset
    filepath: data/08_reporting/{experiment}/{table}.csv
