"""Creating or migrating an MLflow SQLite store one process at a time.

A new ``mlflow.db`` gets its schema from the first process that opens it (MLflow's migrations), and kedro-mlflow then
creates the project's experiment (a look-up, then an insert). Two ``kedro run`` started together in a new project
both migrate, and one dies (``duplicate column name``, alembic's ``0 found``), or both insert the experiment. Here a
``kedro run`` takes an exclusive lock on ``<store>.lock`` beside the store before kedro-mlflow opens it
(:class:`~overproj_pipeline.framework.hooks.StartChecksHook`) and lets it go once kedro-mlflow is set up
(:class:`StoreReadyHook`, the last hook of ``after_context_created``), so the second process opens a store that is
complete. The kernel releases the lock of a process that dies.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from kedro.framework.hooks import hook_impl

log = logging.getLogger(__name__)

STORE_LOCK_TIMEOUT_S = 300.0  # then the run goes on without the lock (and says so)


def sqlite_store(uri: str | None, project: Path) -> Path | None:
    """The file of a ``sqlite:///`` tracking URI (a relative one from the project folder, as ``kedro run`` opens it
    there); ``None`` for any other store."""
    if not uri or not uri.startswith("sqlite:///"):
        return None
    path = Path(uri.removeprefix("sqlite:///").split("?")[0])
    return path if path.is_absolute() else project / path


class StoreLock:
    """The lock of one process on ``<store>.lock`` (``flock``), held from :meth:`acquire` to :meth:`release`."""

    def __init__(self):
        self._handle = None

    def acquire(self, store: Path, timeout_s: float = STORE_LOCK_TIMEOUT_S) -> bool:
        """Wait (at most ``timeout_s``) for the lock beside ``store``; False where it could not be had."""
        try:
            import fcntl
        except ImportError:  # no flock (Windows): as before
            return False
        self.release()  # a session of this process that failed before releasing it
        path = store.with_name(store.name + ".lock")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(path, "a+b")
        except OSError as err:
            log.warning("could not open %s (%s): opening the MLflow store without its lock", path, err)
            return False
        end, waited = time.monotonic() + timeout_s, False
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > end:
                    log.warning("%s stayed locked for %.0f s: opening the MLflow store without it", path, timeout_s)
                    handle.close()
                    return False
                if not waited:
                    log.info("waiting for another run that sets up the MLflow store %s (lock %s)", store, path)
                    waited = True
                time.sleep(0.05)
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()).encode())
        handle.flush()
        self._handle = handle
        return True

    def release(self) -> None:
        if self._handle is not None:
            import fcntl

            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None


STORE_LOCK = StoreLock()


class StoreReadyHook:
    """Releases :data:`STORE_LOCK` once every ``after_context_created`` hook (kedro-mlflow's) has run."""

    @hook_impl(trylast=True)
    def after_context_created(self, context) -> None:
        STORE_LOCK.release()
