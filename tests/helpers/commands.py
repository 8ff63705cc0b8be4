"""Commands the tests run as processes: :func:`run` (like ``subprocess.run`` with ``capture_output=True,
text=True``) and :func:`popen`. A ``kedro`` command is forked from this worker's zygote (tests/helpers/zygote.py)
when that is the same as starting it, which saves its imports; any other command is started as usual."""

from __future__ import annotations

import locale
import os
import subprocess
import tempfile
from functools import partial
from pathlib import Path

from tests.helpers import ROOT
from tests.helpers.servers import subprocess_env
from tests.helpers.zygote import CALL_TIME, Zygote, limit_file_size

SWITCH = "OVERPROJ_TEST_ZYGOTE"  # 0: start every command as a new process (to compare, or to rule the zygote out)
_zygote: Zygote | None = None
_retired: list[Zygote] = []  # zygotes of an earlier environment, kept while commands they forked still run
_restarts = 0
MAX_RESTARTS = 8  # a worker's environment changes a few times (MLflow's settings, set once); past this, start


def _standard(env: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if k not in CALL_TIME}


def zygote() -> Zygote:
    """This process's zygote, with the environment of :func:`subprocess_env`: started on first use, and again
    when that environment has changed since (a session in this process sets MLflow's variables, for example), at
    most :data:`MAX_RESTARTS` times."""
    global _zygote, _restarts
    env = subprocess_env()
    for old in [z for z in _retired if not z.running()]:  # a retired zygote ends once its commands have
        old.close()
        _retired.remove(old)
    stale = _zygote is not None and (_zygote.proc.poll() is not None or _standard(_zygote.env) != _standard(env))
    if stale and _restarts < MAX_RESTARTS:
        _retired.append(_zygote)
        _zygote, _restarts = None, _restarts + 1
    if _zygote is None:
        _zygote = Zygote(env, ROOT)
    return _zygote


def close() -> None:
    global _zygote
    for z in [*_retired, *([_zygote] if _zygote is not None else [])]:
        z.close()
    _retired.clear()
    _zygote = None


def popen(
    args,
    *,
    cwd: Path,
    env: dict[str, str],
    stdout=None,
    stderr=None,
    start_new_session=False,
    limit_bytes: int | None = None,
):
    """Start ``args`` in ``cwd`` with exactly ``env``: a forked :class:`~tests.helpers.zygote.ForkedProcess` or a
    :class:`subprocess.Popen`. ``stdout``/``stderr``: an open file, ``subprocess.DEVNULL``, ``subprocess.STDOUT``
    (stderr only) or None (this process's); ``limit_bytes``: a file size limit (``ulimit -f``)."""
    args = [str(a) for a in args]
    forker = zygote() if os.environ.get(SWITCH) != "0" else None
    if forker is not None and forker.accepts(args, env):
        with open(os.devnull, "r+") as null:
            out = _fd(stdout, 1, null)
            err = out if stderr == subprocess.STDOUT else _fd(stderr, 2, null)
            return forker.start(args, cwd, env, [null.fileno(), out, err], start_new_session, limit_bytes)
    return subprocess.Popen(
        args,
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=stderr,
        start_new_session=start_new_session,
        preexec_fn=partial(limit_file_size, limit_bytes) if limit_bytes is not None else None,
    )


def _fd(stream, default: int, null) -> int:
    """The file descriptor of ``stream`` as Popen takes it: a file, ``subprocess.DEVNULL``, or None (``default``)."""
    if stream is None:
        return default
    return null.fileno() if stream == subprocess.DEVNULL else stream.fileno()


def run(
    args, *, cwd: Path, env: dict[str, str] | None = None, timeout: float | None = None, limit_bytes: int | None = None
) -> subprocess.CompletedProcess:
    """Run ``args`` to its end (``env``: :func:`subprocess_env` by default); its output as text. Past ``timeout``
    seconds it is killed and :class:`subprocess.TimeoutExpired` raised, as ``subprocess.run`` does."""
    env = subprocess_env() if env is None else env
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = popen(args, cwd=cwd, env=env, stdout=out, stderr=err, limit_bytes=limit_bytes)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise
        out.seek(0)
        err.seek(0)
        text = tuple(_text(f.read()) for f in (out, err))
    return subprocess.CompletedProcess(args, proc.returncode, *text)


def _text(data: bytes) -> str:
    """Output as ``subprocess.run(..., text=True)`` decodes it: the locale's encoding, universal newlines."""
    return data.decode(locale.getpreferredencoding(False)).replace("\r\n", "\n").replace("\r", "\n")
