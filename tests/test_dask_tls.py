"""Dask over TLS (docs/distributed.md, Several machines): the ``dask.tls`` settings are checked key by key, and a
real ``dask scheduler`` and ``dask worker`` on 127.0.0.1 with certificates made here train a tiny grid through the
project's runner, while a client without a certificate of the cluster's authority, or without TLS, is refused."""

from __future__ import annotations

import socket
import ssl
import subprocess
import time

import pandas as pd
import pytest

from overproj_pipeline.core import evaluation, runs
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.experiment import run_specs, validate_experiment
from overproj_pipeline.core.inputs import preprocess
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.framework import distributed
from tests.helpers.servers import free_port, stop, subprocess_env
from tests.helpers.small_set import SMALL_SET
from tests.helpers.tls import make_certificates

PRESETS = {
    "XS": {"batch_size": 16, "lr": 5.81e-3, "scheduler": "one_cycle_momentum", "eps": 1.43e-10, "weight_decay": 1.52e-5}
}
METRICS = ["test_acc", "test_ME", "best_epoch", "best_val_loss"]


@pytest.fixture
def certs(tmp_path) -> dict:
    return {k: str(v) for k, v in make_certificates(tmp_path / "tls").items()}


def _tls(certs: dict, role: str = "client") -> dict:
    return {"ca_file": certs["ca"], "cert": certs[role], "key": certs[f"{role}-key"]}


def test_tls_settings_are_checked_key_by_key(certs, tmp_path):
    address = "tls://10.0.0.5:8786"
    exp = validate_experiment(
        "train",
        {
            "epochs": 1,
            "grid": {"set": ["A"], "arch": ["M"]},
            "runner": "dask",
            "dask": {"scheduler_address": address, "tls": _tls(certs)},
        },
    )
    runner = distributed.stack_runner(exp.runner, exp.dask)
    assert runner.tls == (certs["ca"], certs["client"], certs["client-key"])
    security = runner.security()
    assert security.require_encryption and security.tls_client_cert == certs["client"]
    assert (
        distributed.stack_runner(
            "dask", validate_experiment("train", {"epochs": 1, "grid": {"set": ["A"], "arch": ["M"]}}).dask
        ).security()
        is None
    )  # LocalCluster: no TLS
    missing = str(tmp_path / "nope.pem")
    for tls, where, message in (
        ({"ca_file": certs["ca"], "cert": certs["client"]}, address, r"dask\.tls\.key is missing"),
        ({**_tls(certs), "certfile": "x"}, address, r"dask\.tls\.certfile is not a known parameter"),
        ({**_tls(certs), "cert": ""}, address, r"dask\.tls\.cert"),
        ({**_tls(certs), "key": missing}, address, rf"dask\.tls\.key is '{missing}', which is not a file"),
        (_tls(certs), "tcp://10.0.0.5:8786", r"dask\.scheduler_address must be the scheduler's tls:// address"),
        (_tls(certs), None, r"dask\.scheduler_address must be .* got None"),
        (None, address, r"is a TLS address: set dask\.tls"),
    ):
        with pytest.raises(ConfigError, match=message):
            distributed.tls_files(tls, where)


def _start(command: list[str], log_path, cwd) -> subprocess.Popen:
    with open(log_path, "w") as log:
        return subprocess.Popen(
            command, cwd=cwd, env=subprocess_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )


def _wait_for(log_path, text: str, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while text not in log_path.read_text():
        assert proc.poll() is None, f"exited:\n{log_path.read_text()[-3000:]}"
        assert time.monotonic() < deadline, f"no {text!r} within {timeout} s:\n{log_path.read_text()[-3000:]}"
        time.sleep(0.5)


def _without_client_certificate(port: int, ca_file: str) -> str:
    """What a TLS connection to the scheduler gets when it trusts the cluster's authority but shows no certificate
    of its own (a TLS 1.3 server sends its refusal after the handshake, at the first read)."""
    context = ssl.create_default_context(cafile=ca_file)
    context.check_hostname = False
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=10) as raw, context.wrap_socket(raw) as tls:
            tls.sendall(b"\0" * 8)
            return "closed" if tls.recv(1) == b"" else "answered"
    except (ssl.SSLError, ConnectionError) as err:
        return str(err)


@pytest.mark.slow
@pytest.mark.process
def test_a_tls_cluster_trains_a_grid_and_refuses_peers_without_a_certificate(certs, tmp_path, monkeypatch):
    port = free_port()
    tls_address = f"tls://127.0.0.1:{port}"
    files = ["--tls-ca-file", certs["ca"]]
    scheduler = [
        "dask",
        "scheduler",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--protocol",
        "tls",
        *files,
        "--tls-cert",
        certs["scheduler"],
        "--tls-key",
        certs["scheduler-key"],
        "--dashboard-address",
        "127.0.0.1:0",
    ]
    worker = [
        "dask",
        "worker",
        tls_address,
        "--host",
        "127.0.0.1",
        "--nworkers",
        "1",
        "--nthreads",
        "1",
        *files,
        "--tls-cert",
        certs["worker"],
        "--tls-key",
        certs["worker-key"],
        "--dashboard-address",
        "127.0.0.1:0",
    ]
    table = simulate_set(SMALL_SET, seed=0, modes=["both_dev"])["both_dev"]
    specs = run_specs("tls", {"epochs": 20, "grid": {"set": ["A"], "arch": ["XS"], "seed": [0, 1]}}, PRESETS, ["A"])
    inputs = preprocess(
        specs, lambda s, m: {"table": table, "camera": SMALL_SET["camera"], "digest": s, "source": s}, "train"
    )
    local = evaluation.evaluate(specs, inputs, runs.train(specs, inputs, reuse=False))[1]

    procs = [_start(scheduler, tmp_path / "scheduler.log", tmp_path)]
    try:
        _wait_for(tmp_path / "scheduler.log", "Scheduler at:", procs[0])
        procs.append(_start(worker, tmp_path / "worker.log", tmp_path))
        runner = distributed.DaskStackRunner(tls_address, tls=tuple(_tls(certs).values()))
        trained = runs.train(specs, inputs, reuse=False, stack_runner=runner)
        pd.testing.assert_frame_equal(evaluation.evaluate(specs, inputs, trained)[1][METRICS], local[METRICS])

        monkeypatch.setattr(distributed, "CONNECT_TIMEOUT_S", 5)
        with pytest.raises(ConnectionError, match=f"tcp://127.0.0.1:{port}"):  # no TLS at all
            with distributed.DaskStackRunner(f"tcp://127.0.0.1:{port}").client():
                pass
        other = make_certificates(tmp_path / "other", ("client",))  # a certificate of another authority
        with pytest.raises(ConnectionError, match=tls_address):
            with distributed.DaskStackRunner(
                tls_address, tls=(str(other["ca"]), str(other["client"]), str(other["client-key"]))
            ).client():
                pass
        refused = _without_client_certificate(port, certs["ca"])
        # the server's alert, or (a loaded machine) the connection closed before the alert is read
        assert "certificate required" in refused or "EOF occurred in violation of protocol" in refused, refused
    finally:
        for proc in reversed(procs):
            stop(proc)
    assert f"Scheduler at:     {tls_address}" in (tmp_path / "scheduler.log").read_text()
    assert "Registered to:      " + tls_address in (tmp_path / "worker.log").read_text()
