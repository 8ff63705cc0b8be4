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
import zipfile
import zlib
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.core.inputs import arrays_digest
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


def _make_folder(folder: Path) -> None:
    """``folder`` and its parents; an error names the first one that could not be made."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        if not err.filename:
            err.filename = str(folder)
        raise


def _last_written(folder: Path) -> Path | None:
    """The file of ``folder`` written last (the one a failed write was writing)."""
    files = [p for p in folder.rglob("*") if p.is_file()] if folder.is_dir() else []
    return max(files, key=lambda p: p.stat().st_mtime_ns, default=None)


def write_folder(path: Path, write) -> None:
    """Build a folder with ``write(tmp)`` under a temporary name, then swap it in whole."""
    tmp = _temp_path(path)
    try:
        _make_folder(path.parent)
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
        tmp = _temp_path(path)  # created by the writer, so with the umask's mode
        try:
            _make_folder(path.parent)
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


DIGEST_SUFFIX = ".sha256"  # the sidecar of a checkpoint or model-input file: its sha256, one line


def digest_path(path: Path) -> Path:
    """The sidecar ``<file>.sha256`` beside ``path``."""
    return path.with_name(path.name + DIGEST_SUFFIX)


def recorded_digest(path: Path) -> str | None:
    """The sha256 that the sidecar of ``path`` records; ``None`` for a file written before digests were kept."""
    sidecar = digest_path(path)
    return sidecar.read_text().split()[0] if sidecar.is_file() and sidecar.read_text().strip() else None


def _producer(path: Path, layer: str) -> str:
    """``kedro run --pipelines=<experiment>`` for a file under ``data/<layer>/<experiment>/``."""
    for parent in path.parents:
        if parent.parent.name == layer:
            return f"kedro run --pipelines={parent.name}"
    return "the pipeline that wrote it"


class _DigestedDataset(_AtomicFileDataset):
    """A file with a sidecar ``<file>.sha256`` (:func:`digest_path`), written before the file and checked on every
    load; subclasses define ``_digest(data)``."""

    def save(self, data: Any) -> None:
        path = Path(self._filepath)
        _TextFile(str(digest_path(path))).save(self._digest(data) + "\n")  # first: a file older than it mismatches
        super().save(data)


class _TextFile(_AtomicFileDataset):
    def _write(self, data: str, path: Path) -> None:
        path.write_text(data)


class NpzDataset(_DigestedDataset):
    """A dict of numpy arrays as one ``.npz`` file (no pickled objects), with the sha256 of its arrays
    (:func:`~overproj_pipeline.core.inputs.arrays_digest`) beside it. Arrays that do not match it, or a file that
    cannot be read, are a ``DatasetError`` naming the file, both digests and the command that writes it again."""

    def _digest(self, data: dict[str, np.ndarray]) -> str:
        return arrays_digest(data)

    def _read(self, path: Path) -> dict[str, np.ndarray]:
        fix = f"a plain run of `{_producer(path, '05_model_input')}` (no --from-nodes) prepares it again"
        try:
            with np.load(path, allow_pickle=False) as npz:
                data = {k: npz[k] for k in npz.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
            raise DatasetError(f"model inputs {path} cannot be read ({_first_line(err)}); {fix}") from None
        expected, actual = recorded_digest(path), arrays_digest(data)
        if expected is not None and actual != expected:
            raise DatasetError(
                f"model inputs {path} are corrupt: the sha256 of their arrays is {actual}, {digest_path(path).name} "
                f"records {expected}; {fix}"
            )
        return data

    def _write(self, data: dict[str, np.ndarray], path: Path) -> None:
        with open(path, "wb") as f:
            np.savez(f, **data)


class TorchDataset(_DigestedDataset):
    """A checkpoint (nested dicts / lists of tensors, numbers and strings) as one ``torch.save`` file, the bytes of
    :func:`~overproj_pipeline.core.runs.checkpoint_bytes`, with their sha256 beside it (``<file>.sha256``, also the
    ``checkpoint_sha256`` tag of the checkpoint's MLflow run).

    A file whose bytes do not match the sidecar is fetched again from MLflow (the run tagged with that sha256) and
    written again; where MLflow has no intact copy, or a file cannot be read (empty, truncated, overwritten), it is a
    ``DatasetError`` that says how to get it back: a checkpoint of ``data/06_models/<experiment>/`` is also the
    ``checkpoint`` artifact of the MLflow run that trained it, and a plain run of the experiment's pipeline (its
    train step reuses that finished run by its run key, or trains it again) writes the file again.
    """

    def save(self, data: Any) -> None:
        from overproj_pipeline.core.runs import checkpoint_bytes

        super().save(checkpoint_bytes(data))  # serialised once: the file's bytes and its digest's

    def _digest(self, content: bytes) -> str:
        from overproj_pipeline.core.runs import checkpoint_digest

        return checkpoint_digest(content)

    def _read(self, path: Path) -> Any:
        from overproj_pipeline.core.runs import checkpoint_digest, checkpoint_from_bytes

        content = path.read_bytes()
        expected, actual = recorded_digest(path), checkpoint_digest(content)
        if expected is not None and actual != expected:
            content = self._fetch_again(path, expected, actual)
        try:
            return checkpoint_from_bytes(content)
        except Exception as err:  # a damaged file: the unpickler's and the zip reader's errors, whatever they are
            size = len(content)
            detail = "it is empty" if size == 0 else f"{size} bytes, truncated or not a torch file: {_first_line(err)}"
            raise DatasetError(f"checkpoint {path} cannot be read ({detail}). {self._recovery(path)}") from None

    def _fetch_again(self, path: Path, expected: str, actual: str) -> bytes:
        """The checkpoint whose sha256 is ``expected``, from MLflow, written again to ``path``; else an error."""
        from overproj_pipeline.tracking.mlflow_tracker import fetch_checkpoint

        try:
            found, why = fetch_checkpoint(expected), "no MLflow run has an intact copy"
        except Exception as err:  # an unreachable store
            found, why = None, f"MLflow could not be asked: {_first_line(err)}"
        if found is None:
            raise DatasetError(
                f"checkpoint {path} is corrupt: its sha256 is {actual}, {digest_path(path).name} and MLflow record "
                f"{expected}, and {why}. {self._recovery(path)}"
            )
        content, run_id = found
        tmp = _temp_path(path)
        try:
            tmp.write_bytes(content)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        log.warning(
            "checkpoint %s was corrupt (sha256 %s, recorded %s): fetched it again from MLflow run %s",
            path,
            actual,
            expected,
            run_id,
        )
        return content

    def _recovery(self, path: Path) -> str:
        command = (self.metadata or {}).get("produced_by")
        if command is None and path.parent.parent.name == "06_models":
            command = f"kedro run --pipelines={path.parent.name}"
        rerun = f"`{command}`" if command else "the pipeline that trained it"
        return (
            f"A plain run of {rerun} (no --from-nodes, reuse on) fetches it again from MLflow, where the run "
            f"that trained it keeps it as artifact {CHECKPOINT_ARTIFACT}, or trains it again where MLflow lost it; "
            f"or fetch it yourself: `mlflow artifacts download -r <model_run_id> -a {CHECKPOINT_ARTIFACT}` "
            f"(model_run_id: see results.csv) to {path}"
        )

    def _write(self, content: bytes, path: Path) -> None:
        path.write_bytes(content)
