# All I/O of the project. Dataset factories: one entry per kind of artefact, not per set.
# Datasets of overproj_pipeline.datasets write to a temporary file and rename it into place.

# --- simulate ---------------------------------------------------------------
# A set is one folder written whole by the simulate pipeline (every mode's poses.parquet and
# coordinates_{train,val,test}.json, camera.json, previews/, manifest.json with each file's sha256).
# The per-mode readers check the manifest, so no step reads a set mixed from two simulate runs.
"OverheadSimIntenseye.{set}":
  type: overproj_pipeline.datasets.SimulatedSetDataset
  path: data/01_raw/OverheadSimIntenseye/{set}
  artifact_path: previews/{set}
  metadata: {produced_by: "kedro run --pipelines=simulate --params simulate.generate=[{set}]"}

_poses: &poses
  type: overproj_pipeline.datasets.SimulatedPosesDataset
  path: data/01_raw/OverheadSimIntenseye/{set}
  mode: "{mode}"
  metadata: {produced_by: "kedro run --pipelines=simulate --params simulate.generate=[{set}]"}

"{set}.{mode}.poses": *poses
"{set}__{mode}__poses": *poses  # the same, without dots (Kedro reserves them for namespaces)

"{set}.{mode}.coordinates":
  type: overproj_pipeline.datasets.SimulatedCoordinatesDataset
  path: data/01_raw/OverheadSimIntenseye/{set}
  mode: "{mode}"
  metadata: {produced_by: "kedro run --pipelines=simulate --params simulate.generate=[{set}]"}

_annotations: &annotations
  type: overproj_pipeline.datasets.CoordinatesDataset
  path: data/01_raw/annotations/{set}

"{set}.annotations": *annotations
"{set}__annotations": *annotations

paper_tables:
  type: overproj_pipeline.datasets.JSONDataset
  filepath: data/01_raw/paper_tables.json
  metadata: {produced_by: "git checkout -- data/01_raw/paper_tables.json"}

# --- experiments (train and the ablations) -----------------------------------
"{experiment}.run_specs":
  type: overproj_pipeline.datasets.CSVDataset
  filepath: data/05_model_input/{experiment}/run_specs.csv
  metadata: {produced_by: "kedro run --pipelines={experiment}"}

"{experiment}.results":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: results
  dataset:
    type: overproj_pipeline.datasets.CSVDataset
    filepath: data/07_model_output/{experiment}/results.csv
    metadata: {produced_by: "kedro run --pipelines={experiment}"}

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
