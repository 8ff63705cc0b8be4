"""Files that are never half-written: each is written next to its target under a temporary name that carries the
writer's pid (``.<name>.<pid>.<token>.partial``) and renamed into place; :func:`remove_stale_partials` removes what
a killed writer left. Parquet, CSV, JSON, text, npz and torch datasets.

A write that the system refuses (a full disk, a file size limit) is a ``DatasetError`` that names the file being
written and the cause (:func:`write_error`); a checkpoint that cannot be read says how to get it back."""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import secrets
import shutil
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.core.processes import pid_alive

log = logging.getLogger(__name__)

TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.(?P<kind>partial|old)$")
MANIFEST = "manifest.json"
CHECKPOINT_ARTIFACT = "checkpoint/checkpoint.pt"  # where a trained run keeps its checkpoint (tracking.mlflow_tracker)
CAMERA = "camera.json"


def _temp_path(path: Path, kind: str = "partial") -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.{kind}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def remove_stale_partials(root: str | Path) -> list[Path]:
    """Remove the temporary files and folders that dead writers left under ``root``; returns them.

    A folder a writer had moved aside (``.old``) is moved back if its target is missing.
    Temporary names of live processes (a run going on beside this one) are left alone.
    """
    root, found = Path(root), []
    if not root.is_dir():
        return found
    for dirpath, dirnames, filenames in os.walk(root):
        for name in [*dirnames, *filenames]:
            match = TEMP_NAME.match(name)
            if match is None or pid_alive(int(match["pid"])):
                continue
            path, target = Path(dirpath) / name, Path(dirpath) / match["target"]
            if match["kind"] == "old" and not target.exists():
                os.replace(path, target)
                log.warning("restored %s, which an interrupted run had moved aside", target)
            else:
                _remove(path)
                log.info("removed %s, left by an interrupted run", path)
            found.append(path)
        dirnames[:] = [d for d in dirnames if not TEMP_NAME.match(d)]
    return found


def _swap_in(tmp: Path, path: Path) -> None:
    """Replace the folder ``path`` by ``tmp``: two renames, undone if interrupted in between."""
    old = _temp_path(path, "old")
    try:
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
    except BaseException:
        if old.exists() and not path.exists():
            os.replace(old, path)
        raise
    finally:
        if old.exists() and path.exists():
            shutil.rmtree(old, ignore_errors=True)


# what the system's refusal of a write means, and what to do
WRITE_CAUSES = {
    errno.EFBIG: "the file size limit of this process (`ulimit -f`) is smaller than the file: raise it and run again",
    errno.ENOSPC: "the disk is full: free space and run again",
    errno.EDQUOT: "the disk quota is used up: free space and run again",
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "no permission to write there",
    errno.EPERM: "no permission to write there",
}


def write_error(path: Path, err: OSError) -> DatasetError:
    """A ``DatasetError`` naming the file ``path`` that could not be written, the system's error and its cause
    (writers that give no errno, such as pyarrow's, are matched by the system's words)."""
    code = err.errno
    if code is None:
        code = next((c for c in WRITE_CAUSES if os.strerror(c) in str(err)), None)
    name = errno.errorcode.get(code, "") if code is not None else ""
    what = f"{err.strerror or os.strerror(code)} ({name})" if name else str(err)
    cause = f": {WRITE_CAUSES[code]}" if code in WRITE_CAUSES else ""
    return DatasetError(f"could not write {path}: {what}{cause}")


def _last_written(folder: Path) -> Path | None:
    """The file of ``folder`` written last (the one a failed write was writing)."""
    files = [p for p in folder.rglob("*") if p.is_file()] if folder.is_dir() else []
    return max(files, key=lambda p: p.stat().st_mtime_ns, default=None)


def write_folder(path: Path, write) -> None:
    """Build a folder with ``write(tmp)`` under a temporary name, then swap it in whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_path(path)
    try:
        tmp.mkdir()
        write(tmp)
        _swap_in(tmp, path)
    except OSError as err:
        failed = Path(err.filename) if err.filename else _last_written(tmp)
        where = path / failed.relative_to(tmp) if failed and failed.is_relative_to(tmp) else (failed or path)
        shutil.rmtree(tmp, ignore_errors=True)
        raise write_error(where, err) from err
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def missing_error(path: Path, metadata: dict | None) -> DatasetError:
    command = (metadata or {}).get("produced_by")
    hint = f"run `{command}`" if command else "run the pipeline that produces it first"
    return DatasetError(f"{path} does not exist; {hint}")


class _AtomicFileDataset(AbstractDataset):
    """Base class: subclasses define ``_read(path)`` and ``_write(data, path)``.

    ``metadata: {produced_by: <command>}`` names the command that creates a missing file.
    """

    def __init__(self, filepath: str, metadata: dict[str, Any] | None = None):
        self._filepath = PurePosixPath(filepath)
        self.metadata = metadata

    def load(self) -> Any:
        path = Path(self._filepath)
        if not path.exists():
            raise missing_error(path, self.metadata)
        return self._read(path)

    def save(self, data: Any) -> None:
        path = Path(self._filepath)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temp_path(path)  # created by the writer, so with the umask's mode
        try:
            self._write(data, tmp)
            os.replace(tmp, path)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            raise write_error(path, err) from err
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def _exists(self) -> bool:
        return Path(self._filepath).exists()

    def _describe(self) -> dict[str, Any]:
        return {"filepath": str(self._filepath)}


def _first_line(err: BaseException) -> str:
    """``<error class>: <first sentence of its message>``."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0].split('. ')[0]}" if text else type(err).__name__


class ParquetDataset(_AtomicFileDataset):
    """A pandas DataFrame as a Parquet file."""

    def _read(self, path: Path) -> pd.DataFrame:
        return pd.read_parquet(path)

    def _write(self, data: pd.DataFrame, path: Path) -> None:
        data.to_parquet(path, index=False)


class CSVDataset(_AtomicFileDataset):
    """A pandas DataFrame as CSV."""

    def _read(self, path: Path) -> pd.DataFrame:
        return pd.read_csv(path)

    def _write(self, data: pd.DataFrame, path: Path) -> None:
        data.to_csv(path, index=False)


class JSONDataset(_AtomicFileDataset):
    """Any JSON-serialisable object."""

    def _read(self, path: Path) -> Any:
        return json.loads(path.read_text())

    def _write(self, data: Any, path: Path) -> None:
        path.write_text(json.dumps(data, indent=1, allow_nan=False))


class TextDataset(_AtomicFileDataset):
    """A string (Markdown, logs)."""

    def _read(self, path: Path) -> str:
        return path.read_text()

    def _write(self, data: str, path: Path) -> None:
        path.write_text(data)


class NpzDataset(_AtomicFileDataset):
    """A dict of numpy arrays as one ``.npz`` file (no pickled objects)."""

    def _read(self, path: Path) -> dict[str, np.ndarray]:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}

    def _write(self, data: dict[str, np.ndarray], path: Path) -> None:
        with open(path, "wb") as f:
            np.savez(f, **data)


class TorchDataset(_AtomicFileDataset):
    """A checkpoint (nested dicts / lists of tensors, numbers and strings) as one ``torch.save`` file.

    A file that cannot be read (empty, truncated, overwritten) is a ``DatasetError`` that says how to get it back: a
    checkpoint of ``data/06_models/<experiment>/`` is also the ``checkpoint`` artifact of the MLflow run that
    trained it, and a plain run of the experiment's pipeline (its train step reuses that finished run by its run key)
    fetches it from there and writes the file again.
    """

    def _read(self, path: Path) -> Any:
        import pickle

        import torch

        try:
            return torch.load(path, weights_only=True)
        except (RuntimeError, EOFError, pickle.UnpicklingError, ValueError) as err:
            size = path.stat().st_size
            detail = "it is empty" if size == 0 else f"{size} bytes, truncated or not a torch file: {_first_line(err)}"
            raise DatasetError(f"checkpoint {path} cannot be read ({detail}). {self._recovery(path)}") from None

    def _recovery(self, path: Path) -> str:
        command = (self.metadata or {}).get("produced_by")
        if command is None and path.parent.parent.name == "06_models":
            command = f"kedro run --pipelines={path.parent.name}"
        rerun = f"`{command}`" if command else "the pipeline that trained it"
        return (
            f"A plain run of {rerun} (no --from-nodes, reuse on) fetches it again from MLflow, where the run "
            f"that trained it keeps it as artifact {CHECKPOINT_ARTIFACT}; or fetch it yourself: `mlflow artifacts "
            f"download -r <model_run_id> -a {CHECKPOINT_ARTIFACT}` (model_run_id: see results.csv) to {path}"
        )

    def _write(self, data: Any, path: Path) -> None:
        import torch

        torch.save(data, path)
