"""Stacks of a grid as tasks on a Dask distributed cluster (an experiment's ``runner: dask``).

Each stack is one task; a large stack (XL) is split into one sub-stack per worker thread, as
:func:`~overproj_pipeline.core.training.stacked.train_stack` splits it over local processes, so every run's numbers are
those of the local runner. A task carries its runs' preprocessed arrays (the model inputs, pickled with the task):
a worker needs no file of the driver, only this package installed.

The driver keeps the tracker: it opens every run before the tasks are submitted and logs and closes each run once,
from the result that Dask returns. A task that raised is retried ``retries`` times, and the task of a worker lost
mid-stack is rescheduled on another worker by Dask itself; either way its runs are logged once. A task that fails
for good ends its still-open runs as FAILED (KILLED on Ctrl-C), as the local runner does.

A scheduler runs the code its clients send (tasks are pickles), so a cluster on other machines must be reachable
only by its own clients: ``dask.tls`` (``{ca_file, cert, key}``, PEM files) connects to a ``tls://`` scheduler with
a client certificate and requires encryption (:func:`tls_files`, :meth:`DaskStackRunner.security`); the scheduler
and workers, started with the same CA's certificates, refuse a peer without one (docs/distributed.md).
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import Field

from overproj_pipeline.core import cpu
from overproj_pipeline.core.config import ConfigError, Strict, validate
from overproj_pipeline.core.training.progress import duration, interval_s
from overproj_pipeline.core.training.stacked import sub_stacks, train_part

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 30  # for the scheduler to answer
WORKERS_TIMEOUT_S = 120  # for its first worker to join
NO_WORKER_DEADLINE_S = 120  # for a worker to join again, once the scheduler has lost all of them mid-run
WATCH_S = 2.0  # how often the driver looks at the cluster while tasks run


def train_task(job: tuple) -> tuple[list, float]:
    """Train one (sub-)stack job on a worker, single-threaded: (its :class:`RunResult` list, seconds)."""
    start = time.perf_counter()
    results = train_part(job)
    return results, time.perf_counter() - start


def _cost(job: tuple) -> int:
    """Training work of a job (runs x steps x parameters), to submit the longest tasks first."""
    configs, hidden, batch_size, _, options = job
    widths = [4, *hidden, 2]
    params = sum((a + 1) * b for a, b in zip(widths, widths[1:]))
    steps = max(-(-len(c.X_train) // batch_size) for c in configs) * options["epochs"]
    return len(configs) * steps * params


PemFile = Annotated[str, Field(min_length=1)]


class DaskTls(Strict):
    """``dask.tls``: the PEM files of the client's TLS connection to the scheduler."""

    ca_file: PemFile  # the certificate authority that signed the scheduler's and workers' certificates
    cert: PemFile  # this client's certificate (signed by the same authority)
    key: PemFile  # its private key


def tls_files(
    tls: dict[str, Any] | None, scheduler_address: str | None, prefix: str = "dask.tls"
) -> tuple[str, str, str] | None:
    """``(ca_file, cert, key)`` of the ``dask.tls`` settings, or ``None`` without them; a :class:`ConfigError` names
    the key of a missing, unknown or unreadable file, and a ``dask.tls`` without a ``tls://`` scheduler address."""
    if tls is None:
        if str(scheduler_address or "").startswith("tls://"):
            import dask

            if not dask.config.get("distributed.comm.tls.ca-file", None):
                raise ConfigError(
                    f"dask.scheduler_address {scheduler_address} is a TLS address: set {prefix} "
                    "({ca_file: ..., cert: ..., key: ...}, PEM files) to connect to it"
                )
        return None
    settings = validate(DaskTls, dict(tls), prefix)
    if not str(scheduler_address or "").startswith("tls://"):
        raise ConfigError(
            f"{prefix} is set, so dask.scheduler_address must be the scheduler's tls:// address (e.g. "
            f"tls://10.0.0.5:8786), got {scheduler_address!r} (a LocalCluster, no address, needs no TLS)"
        )
    files = []
    for key in DaskTls.model_fields:
        path = os.path.expanduser(getattr(settings, key))
        if not os.path.isfile(path):
            raise ConfigError(f"{prefix}.{key} is {path!r}, which is not a file")
        if not os.access(path, os.R_OK):
            raise ConfigError(f"{prefix}.{key} is {path!r}, which this process cannot read")
        files.append(path)
    return tuple(files)


async def _close_http_server(cluster) -> None:
    """Close the HTTP server of a LocalCluster's scheduler. Dask's scheduler starts one whatever its dashboard setting:
    ``dashboard_address=None`` only leaves out the dashboard's pages, and the server still listens, on port 8787 by
    default (where a user takes it for a dashboard). A run's own cluster needs none; for a dashboard, start a
    scheduler yourself (``dask scheduler`` serves one on 8787 when bokeh is installed) and set
    ``dask.scheduler_address``."""
    cluster.scheduler.http_server.stop()
    cluster.scheduler.services.pop("dashboard", None)
    cluster.scheduler_info.get("services", {}).pop("dashboard", None)  # what the cluster and its clients link to


@dataclass(frozen=True)
class DaskStackRunner:
    """Trains stacks as Dask tasks: on the cluster at ``scheduler_address``, else on a LocalCluster of ``workers``
    single-threaded worker processes (default: one per core, :func:`overproj_pipeline.core.cpu.training_workers`).
    ``tls``: ``(ca_file, cert, key)`` of a TLS connection to the scheduler (:func:`tls_files`)."""

    scheduler_address: str | None = None
    workers: int | None = None
    retries: int = 2
    tls: tuple[str, str, str] | None = None

    def security(self):
        """The client's ``distributed.Security``: TLS with this client's certificate, encryption required; ``None``
        without ``tls`` (Dask's own configuration applies)."""
        if self.tls is None:
            return None
        from dask.distributed import Security

        ca_file, cert, key = self.tls
        return Security(tls_ca_file=ca_file, tls_client_cert=cert, tls_client_key=key, require_encryption=True)

    @contextmanager
    def client(self):
        from dask.distributed import Client, LocalCluster

        if self.scheduler_address:
            try:
                client = Client(self.scheduler_address, timeout=CONNECT_TIMEOUT_S, security=self.security())
            except (OSError, TimeoutError) as err:
                raise ConnectionError(
                    f"dask.scheduler_address {self.scheduler_address}: no Dask scheduler answered "
                    f"within {CONNECT_TIMEOUT_S} s ({err}); start one with `dask scheduler` and "
                    "workers with `dask worker <address>`"
                ) from None
            with client:
                try:
                    client.wait_for_workers(1, timeout=WORKERS_TIMEOUT_S)
                except TimeoutError:
                    raise ConnectionError(
                        f"dask.scheduler_address {self.scheduler_address}: no worker joined within "
                        f"{WORKERS_TIMEOUT_S} s; start some with `dask worker "
                        f"{self.scheduler_address}`"
                    ) from None
                yield client
            return
        import dask

        n = cpu.training_workers(self.workers)
        # one task at a time per worker: a queued task waits at the scheduler for the first free worker; no HTTP
        # routes (dashboard, JSON, Prometheus): a run's own cluster serves nothing (see _close_http_server)
        with (
            dask.config.set(
                {
                    "distributed.scheduler.worker-saturation": 1.0,
                    "distributed.scheduler.http.routes": [],
                    "distributed.worker.http.routes": [],
                }
            ),
            LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},  # not 8787, see _close_http_server
                silence_logs=logging.WARNING,
            ) as cluster,
        ):
            cluster.sync(_close_http_server, cluster)
            with Client(cluster) as client:
                yield client

    def train_jobs(self, jobs, ctx) -> dict[str, dict]:
        """Train the stack jobs (:class:`~overproj_pipeline.core.runs.StackJob`, claimed here, all before any task is
        submitted) as tasks; one checkpoint per run name (:func:`~overproj_pipeline.core.runs.finish_stack`)."""
        from overproj_pipeline.core import runs

        with self.client() as client:
            threads = sum(client.nthreads().values())
            jobs = list(jobs)  # claims each stack: the runs another process trains are left to it
            token, tasks = uuid.uuid4().hex[:8], []
            for job in jobs:
                for p, members in enumerate(sub_stacks(len(job.rows), job.hidden, threads, job.options), 1):
                    key = f"stack-{job.number}-{job.desc.replace(' ', '_')}-part{p}-{token}"
                    tasks.append((key, job.part(members), job, members))
            log.info(
                "%d stacks as %d tasks on %d Dask worker threads (%s)",
                len(jobs),
                len(tasks),
                threads,
                self.scheduler_address or "LocalCluster",
            )
            tasks.sort(key=lambda task: -_cost(task[1]))  # longest first: idle workers take tasks as they come
            out: dict[str, dict] = {}
            with ctx.tracker.closing_on_error([i for job in jobs for i in job.run_ids]):
                futures = {
                    client.submit(train_task, part, key=key, pure=False, retries=self.retries, priority=_cost(part)): (
                        key,
                        job,
                        members,
                    )
                    for key, part, job, members in tasks
                }
                try:
                    for done, finished in enumerate(self._completed(client, futures), 1):
                        key, job, members = futures[finished]
                        trained, seconds = finished.result()
                        log.info(
                            "task %d/%d %s: trained %d runs in %.1f s", done, len(tasks), key, len(members), seconds
                        )
                        out.update(runs.finish_stack(ctx, job, trained, seconds, members))
                finally:
                    client.cancel(list(futures))
            return out

    def _completed(self, client, futures: dict):
        """The futures as they complete. Every :func:`interval_s` a line says how many tasks are done; while the
        scheduler has no worker a warning says so, and after :data:`NO_WORKER_DEADLINE_S` without one the run stops
        with a :class:`ConnectionError` (its open runs end as FAILED)."""
        from dask.distributed import wait

        pending, total, start, every = set(futures), len(futures), time.monotonic(), interval_s()
        last_note, alone_since = start, None
        where = self.scheduler_address or "LocalCluster"
        while pending:
            try:
                done, pending = wait(pending, timeout=WATCH_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            yield from done
            now = time.monotonic()
            if not pending:
                break
            if not client.nthreads():
                if alone_since is None:
                    alone_since = now
                    log.warning(
                        "the Dask scheduler %s has no worker: %d tasks wait; start one with `dask worker %s` (the run "
                        "stops after %d s without one)",
                        where,
                        len(pending),
                        self.scheduler_address or "<address>",
                        NO_WORKER_DEADLINE_S,
                    )
                elif now - alone_since > NO_WORKER_DEADLINE_S:
                    raise ConnectionError(
                        f"the Dask scheduler {where} has had no worker for {NO_WORKER_DEADLINE_S} s, with "
                        f"{len(pending)} of {total} tasks left: start workers (`dask worker "
                        f"{self.scheduler_address or '<address>'}`) and run again (finished runs are reused)"
                    )
            elif alone_since is not None:
                log.info("the Dask scheduler %s has workers again", where)
                alone_since = None
            if now - last_note >= every:
                last_note = now
                log.info(
                    "%d of %d tasks done, %s elapsed (on %d Dask worker threads)",
                    total - len(pending),
                    total,
                    duration(now - start),
                    sum(client.nthreads().values()),
                )


def stack_runner(runner: str, dask_settings) -> DaskStackRunner | None:
    """The stack runner of an experiment's ``runner`` and ``dask`` settings (``None``: train here)."""
    if runner == "local":
        return None
    tls = tls_files(getattr(dask_settings, "tls", None), dask_settings.scheduler_address)
    return DaskStackRunner(dask_settings.scheduler_address, dask_settings.workers, dask_settings.retries, tls)
