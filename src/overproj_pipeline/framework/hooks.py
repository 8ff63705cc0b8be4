"""Project hooks."""

import atexit
import logging
import os
import signal
import threading
from pathlib import Path

import yaml
from kedro.framework.hooks import hook_impl

from overproj_pipeline.core import numerics
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.framework.store_lock import STORE_LOCK, sqlite_store

log = logging.getLogger(__name__)

PROBE_TIMEOUT_S = 5.0  # for an http(s) tracking server to answer /health (MLflow itself retries for minutes)


class StartChecksHook:
    """Checks made once the context exists and before kedro-mlflow sets up tracking (``tryfirst``), so that a
    wrong setting fails at once, with its name, and creates nothing:

    - the run env (``--env NAME``, default ``local``) must be a folder of ``conf/``: Kedro only warns that it finds
      no configuration there, and kedro-mlflow, finding no ``mlflow.yml``, falls back to a ``mlruns/`` file store
      that MLflow refuses;
    - an ``http(s)`` tracking URI must answer within :data:`PROBE_TIMEOUT_S` (MLflow retries a dead server for
      about four minutes before it fails); the error names the URI and the file that sets it;
    - then an SQLite store's lock is taken, so that two runs never create or migrate a store at once
      (:mod:`overproj_pipeline.framework.store_lock`).
    """

    @hook_impl(tryfirst=True)
    def after_context_created(self, context) -> None:
        loader = context.config_loader
        conf = Path(loader.conf_source)
        if not conf.is_dir():  # a packaged (archived) conf: nothing to look at here
            return
        env = loader.env or loader.default_run_env
        check_env(conf, env, loader.base_env, loader.env is None)
        check_numerics(context.params)
        project = Path(context.project_path)
        check_tracking_server(conf, [env, loader.base_env], project)
        store = sqlite_store(tracking_uri_source(conf, [env, loader.base_env])[0], project)
        if store is not None:
            STORE_LOCK.acquire(store)  # released once kedro-mlflow has set the store up (StoreReadyHook)


def check_env(conf: Path, env: str, base: str, default: bool) -> None:
    """A run env without its folder under ``conf`` is a :class:`ConfigError` listing the folders there."""
    if not env or env == base or (conf / env).is_dir():
        return
    envs = sorted(p.name for p in conf.iterdir() if p.is_dir() and p.name != base and not p.name.startswith("."))
    known = f"the envs are the folders of {conf.name}/: {', '.join(envs) or '(none)'} (--env {base}: {base} alone)"
    if default:
        raise ConfigError(
            f"{conf.name}/{env}, the default env, does not exist: create it (`mkdir {conf.name}/{env}`, "
            f"it holds local settings such as mlflow.yml) or pass --env; {known}"
        )
    raise ConfigError(f"--env {env}: there is no folder {conf.name}/{env}; {known}")


def check_numerics(params: dict) -> None:
    """The run's ``numerics`` (``$OVERPROJ_NUMERICS`` over the parameters) must be what this process runs with: it
    is applied when the package loads, before torch (:mod:`overproj_pipeline.core.numerics`)."""
    var = numerics.VAR
    wanted = os.environ.get(var) or str(params.get("numerics", "native"))
    where = f"${var}" if os.environ.get(var) else "parameter numerics"
    if wanted not in numerics.CHOICES:
        raise ConfigError(f"{where}: expected one of {list(numerics.CHOICES)}, got {wanted!r}")
    if wanted != numerics.current():
        raise ConfigError(
            f"{where} is {wanted!r} but this process runs {numerics.current()!r} numerics: the setting takes effect "
            f"only before torch loads; set it in conf/<env>/parameters.yml or with {var}={wanted}, not through "
            "--config or code that runs later"
        )
    numerics.verify_torch()
    numerics.verify_numpy()


def tracking_uri_source(conf: Path, envs: list[str]) -> tuple[str | None, Path | None]:
    """The ``server.mlflow_tracking_uri`` of the first env of ``envs`` whose ``mlflow*.yml`` sets it (as
    kedro-mlflow merges them: the run env over base) and that file; else ``MLFLOW_TRACKING_URI`` and ``None``."""
    for env in dict.fromkeys(e for e in envs if e):
        for path in sorted((conf / env).rglob("mlflow*.y*ml")) if (conf / env).is_dir() else []:
            try:
                uri = ((yaml.safe_load(path.read_text()) or {}).get("server") or {}).get("mlflow_tracking_uri")
            except (yaml.YAMLError, AttributeError, OSError):
                continue  # kedro-mlflow reports a broken file itself
            if uri:
                return str(uri), path
    return os.environ.get("MLFLOW_TRACKING_URI"), None


def check_tracking_server(conf: Path, envs: list[str], project: Path) -> None:
    """An ``http(s)`` tracking URI whose server does not answer is a ``ConnectionError`` naming the URI and where
    it was set (any HTTP answer, an error status included, counts as an answer)."""
    import urllib.error
    import urllib.request

    uri, path = tracking_uri_source(conf, envs)
    if not uri or not uri.startswith(("http://", "https://")):
        return
    where = f"server.mlflow_tracking_uri in {os.path.relpath(path, project)}" if path else "MLFLOW_TRACKING_URI"
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=PROBE_TIMEOUT_S):
            return
    except urllib.error.HTTPError:
        return  # it answered
    except TimeoutError:
        reason = f"no answer within {PROBE_TIMEOUT_S:g} s"
    except (urllib.error.URLError, OSError, ValueError) as err:
        cause = getattr(err, "reason", err)
        reason = f"no answer within {PROBE_TIMEOUT_S:g} s" if isinstance(cause, TimeoutError) else str(cause)
    raise ConnectionError(
        f"the MLflow tracking server {uri} ({where}) does not answer: {reason}. Start it (see "
        f"docs/mlflow.md) or set {where} to a running server (or sqlite:///mlflow.db)"
    )


class InterruptedRunsHook:
    """Cleans up after killed runs, and makes SIGTERM end a run like Ctrl+C.

    At the start of each ``kedro run`` (after kedro-mlflow opened its parent run) it tags the
    parent run with this process's host and pid, ends as KILLED the RUNNING runs of processes on
    this host that are gone, and removes their temporary files under ``data/``. During the run
    SIGTERM raises KeyboardInterrupt, so datasets remove their partial files; if the process then
    exits with the pipeline unfinished, its parent run and open child runs end as KILLED.
    """

    def __init__(self):
        self._parent: str | None = None
        self._previous_handler = None
        self._atexit = False

    @hook_impl(trylast=True)
    def before_pipeline_run(self, run_params: dict) -> None:
        import mlflow

        from overproj_pipeline.core.processes import process_tags
        from overproj_pipeline.framework import datasets
        from overproj_pipeline.tracking import mlflow_tracker as tracking

        datasets.remove_stale_partials(Path(run_params["project_path"]) / "data")
        run = mlflow.active_run()
        self._parent = run.info.run_id if run else None
        if run:
            mlflow.set_tags(process_tags())
            for run_id in tracking.end_orphaned_runs(run.info.experiment_id):
                log.warning("MLflow run %s belonged to a process that was killed; ended it as KILLED", run_id)
        if not self._atexit:
            atexit.register(self._end_unfinished)
            self._atexit = True
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, self._terminate)
            if previous != self._terminate:  # still ours after an interrupted run in this process
                self._previous_handler = previous

    @hook_impl
    def after_pipeline_run(self) -> None:
        self._finish()

    @hook_impl
    def on_pipeline_error(self) -> None:
        self._finish()

    def _terminate(self, signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM kills at once
        raise KeyboardInterrupt(f"terminated by signal {signal.Signals(signum).name}")

    def _finish(self) -> None:
        self._parent = None
        if self._previous_handler is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._previous_handler)
        self._previous_handler = None

    def _end_unfinished(self) -> None:
        if self._parent is None:
            return
        from overproj_pipeline.tracking import mlflow_tracker as tracking

        try:
            tracking.end_interrupted(self._parent, "interrupted: the process exited before the pipeline finished")
        except Exception as err:  # exiting anyway; a later run ends the runs of this dead process
            log.warning("could not end MLflow run %s as KILLED: %s", self._parent, err)
