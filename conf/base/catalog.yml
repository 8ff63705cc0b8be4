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
