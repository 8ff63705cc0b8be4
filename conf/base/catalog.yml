# All I/O of the project. Dataset factories: one entry per kind of artefact, not per set.
# Datasets of overproj_pipeline.framework.datasets write to a temporary file and rename it into place.

# --- simulate ---------------------------------------------------------------
# Every simulated set under one dataset. `simulate` saves each selected set as one folder written whole
# (every mode's poses.parquet and coordinates_{train,val,test}.json, camera.json, previews/, manifest.json with
# each file's sha256) and swapped in; sets it did not select are left alone. Loading gives {"<set>/<mode>": loader}
# (lazy, like a PartitionedDataset); a loader checks the whole set against its manifest, so no step reads a set
# mixed from two simulate runs.
simulated_sets:
  type: overproj_pipeline.framework.datasets.SimulatedSetsDataset
  path: data/01_raw/OverheadSimIntenseye
  artifact_path: previews
  metadata: {produced_by: "kedro run --pipelines=simulate --params simulate.generate=[{set}]"}

# Sets in the public JSON format, one folder each (named in `annotation_sets`); {"<set>": loader}.
# An optional camera.json in the folder gives the set's metric error (MME). Each file is read as a stream; one over
# max_file_mb (MiB; about 3,000 objects a MiB) is refused before it is read (null: no limit).
annotations:
  type: overproj_pipeline.framework.datasets.AnnotationSetsDataset
  path: data/01_raw/annotations
  max_file_mb: 256

# One set / mode on its own, for notebooks (`catalog.load("Set01__both_dev__poses")`); no pipeline uses them.
_poses: &poses
  type: overproj_pipeline.framework.datasets.SimulatedPosesDataset
  path: data/01_raw/OverheadSimIntenseye/{set}
  mode: "{mode}"
  metadata: {produced_by: "kedro run --pipelines=simulate --params simulate.generate=[{set}]"}

"{set}.{mode}.poses": *poses
"{set}__{mode}__poses": *poses

"{set}.{mode}.coordinates":
  type: overproj_pipeline.framework.datasets.SimulatedCoordinatesDataset
  path: data/01_raw/OverheadSimIntenseye/{set}
  mode: "{mode}"
  metadata: {produced_by: "kedro run --pipelines=simulate --params simulate.generate=[{set}]"}

_annotations: &annotations
  type: overproj_pipeline.framework.datasets.CoordinatesDataset
  path: data/01_raw/annotations/{set}
  max_file_mb: 256

"{set}.annotations": *annotations
"{set}__annotations": *annotations

paper_tables:
  type: overproj_pipeline.framework.datasets.JSONDataset
  filepath: data/01_raw/paper_tables.json
  metadata: {produced_by: "git checkout -- data/01_raw/paper_tables.json"}

# --- experiments (train and the ablations): one entry per stage's output ------
"{experiment}.run_specs":
  type: overproj_pipeline.framework.datasets.CSVDataset
  filepath: data/05_model_input/{experiment}/run_specs.csv
  metadata: {produced_by: "kedro run --pipelines={experiment}"}

# preprocess: one .npz per (set, mode, transform): <set>/<mode>/{ct,raw}.npz with X_/Y_{train,val,test},
# the test boxes, true pixels and sample ids, and `meta` (JSON: width, height, diagonal, camera, data digest).
"{experiment}.model_inputs":
  type: overproj_pipeline.framework.datasets.PartitionsDataset
  path: data/05_model_input/{experiment}
  dataset: overproj_pipeline.framework.datasets.NpzDataset
  filename_suffix: ".npz"

# train: one checkpoint per run, <run_name>.pt (best-validation weights, history, scores, MLflow run ids).
"{experiment}.models":
  type: overproj_pipeline.framework.datasets.PartitionsDataset
  path: data/06_models/{experiment}
  dataset: overproj_pipeline.framework.datasets.TorchDataset
  filename_suffix: ".pt"

# evaluate: per-sample test predictions (run, sample, box, true and predicted pixel, error), and one result row per
# run; both are also artifacts of the parent run (predictions/, results/).
"{experiment}.predictions":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: predictions
  dataset:
    type: overproj_pipeline.framework.datasets.ParquetDataset
    filepath: data/07_model_output/{experiment}/predictions.parquet
    metadata: {produced_by: "kedro run --pipelines={experiment}"}

"{experiment}.results":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: results
  dataset:
    type: overproj_pipeline.framework.datasets.CSVDataset
    filepath: data/07_model_output/{experiment}/results.csv
    metadata: {produced_by: "kedro run --pipelines={experiment}"}

# calibrate: the danger-zone calibration of every trained run, from its validation split only ({run: levels, bin
# edges, counts, radii, validation scores}); zones: their coverage, radii and alarm rates on the test split, one row
# per (run, level), also an artifact of the parent run (zones/); register: the champions registered per set
# (`<experiment>.champions: true`).
"{experiment}.calibration":
  type: overproj_pipeline.framework.datasets.JSONDataset
  filepath: data/07_model_output/{experiment}/calibration.json
  metadata: {produced_by: "kedro run --pipelines={experiment}"}

"{experiment}.zones":
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: zones
  dataset:
    type: overproj_pipeline.framework.datasets.CSVDataset
    filepath: data/07_model_output/{experiment}/zones.csv
    metadata: {produced_by: "kedro run --pipelines={experiment}"}

"{experiment}.champions":
  type: overproj_pipeline.framework.datasets.JSONDataset
  filepath: data/07_model_output/{experiment}/champions.json
  metadata: {produced_by: "kedro run --pipelines={experiment}"}

# report: <table>.csv and <table>.md per table of the experiment (also artifacts of the parent run, tables/).
"{experiment}.tables":
  type: overproj_pipeline.framework.datasets.ReportTablesDataset
  path: data/08_reporting/{experiment}
  artifact_path: tables

# figures: <name>.png per figure of the experiment (experiment YAML `figures:`; the qualitative pipeline's frames),
# the folder written whole; also artifacts of the parent run (figures/).
"{experiment}.figures":
  type: overproj_pipeline.framework.datasets.ImageFolderDataset
  path: data/08_reporting/{experiment}/figures
  artifact_path: figures
  metadata: {produced_by: "kedro run --pipelines={experiment}"}

# --- report: every table and figure, rebuilt from the MLflow store alone ---------------------------------------
# report.md, with report/tables/<table>.csv and report/figures/<figure>.png beside it; all also artifacts of the
# report's parent run (tables also with mlflow.log_table).
report:
  type: overproj_pipeline.framework.datasets.ReportDataset
  filepath: data/08_reporting/report.md
  metadata: {produced_by: "kedro run --pipelines=report"}

# --- sweep: Optuna studies per preset (the studies themselves live in the storage of `sweep.storage`) -----------
# model inputs and tables: the {experiment}.model_inputs / {experiment}.tables factories above.
# Every trial of every study (state, value, parameters, worker, retries); also an artifact of the parent run.
sweep.trials:
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: sweep
  dataset:
    type: overproj_pipeline.framework.datasets.CSVDataset
    filepath: data/07_model_output/sweep/trials.csv
    metadata: {produced_by: "kedro run --pipelines=sweep"}

# The best hyperparameters per study, one version per sweep: <version>/best_hyperparameters.json.
sweep.best_hyperparameters:
  type: json.JSONDataset
  filepath: data/06_models/sweep/best_hyperparameters.json
  versioned: true

# The same versions read lazily ({<version>/best_hyperparameters: loader}, {} before any sweep) by every
# experiment's build_run_specs; used when hyperparameter_source is `sweep` (the latest version made for the
# grid's sets).
sweep_best_hyperparameters:
  type: overproj_pipeline.framework.datasets.PartitionsDataset
  path: data/06_models/sweep/best_hyperparameters.json
  dataset: json.JSONDataset
  filename_suffix: ".json"

# Optimisation history and parameter importances per study, <study>_{history,importance}.png; also artifacts of
# the parent run under sweep/.
sweep.figures:
  type: overproj_pipeline.framework.datasets.ImageFolderDataset
  path: data/08_reporting/sweep/figures
  artifact_path: sweep
  metadata: {produced_by: "kedro run --pipelines=sweep"}

# --- throughput: Table 12 (inference speed) ----------------------------------------------------------------------
# table12.csv (one row per architecture, backend, threads and batch size, with the machine) and table12.md (beside
# the paper's values); also artifacts of the parent run (throughput/), the table also with mlflow.log_table.
throughput.table:
  type: overproj_pipeline.framework.datasets.ReportTablesDataset
  path: data/08_reporting/throughput
  artifact_path: throughput

# --- beyond: rows beyond the paper (the experiments beyond_seeds and beyond_data_rich use the factories above) ----
# The classical baselines' per-sample test predictions and one row per set x mode x method.
beyond.baseline_predictions:
  type: overproj_pipeline.framework.datasets.ParquetDataset
  filepath: data/07_model_output/beyond/baseline_predictions.parquet
  metadata: {produced_by: "kedro run --pipelines=beyond"}

beyond.baseline_results:
  type: kedro_mlflow.io.artifacts.MlflowArtifactDataset
  artifact_path: baselines
  dataset:
    type: overproj_pipeline.framework.datasets.CSVDataset
    filepath: data/07_model_output/beyond/baseline_results.csv
    metadata: {produced_by: "kedro run --pipelines=beyond"}

# The limit table, seeds with intervals, paired CT differences, baselines and data-rich ceiling (<table>.csv and .md),
# and the limit plot; artifacts of the parent run under beyond/ (the report reads them from there).
beyond.tables:
  type: overproj_pipeline.framework.datasets.ReportTablesDataset
  path: data/08_reporting/beyond
  artifact_path: beyond

beyond.figures:
  type: overproj_pipeline.framework.datasets.ImageFolderDataset
  path: data/08_reporting/beyond/figures
  artifact_path: beyond
  metadata: {produced_by: "kedro run --pipelines=beyond"}
