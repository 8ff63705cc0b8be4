"""Commands the tests run as processes: :func:`run` (like ``subprocess.run`` with ``capture_output=True,
text=True``) and :func:`popen`. A ``kedro`` command is forked from this worker's zygote (tests/helpers/zygote.py)
when that is the same as starting it, which saves its imports; any other command is started as usual."""

from __future__ import annotations

import locale
import os
import resource
import signal
import subprocess
import tempfile
from pathlib import Path

from tests.helpers import ROOT
from tests.helpers.servers import subprocess_env
from tests.helpers.zygote import Zygote

SWITCH = "OVERPROJ_TEST_ZYGOTE"  # 0: start every command as a new process (to compare, or to rule the zygote out)
_zygote: Zygote | None = None


def zygote() -> Zygote:
    """This process's zygote, started on first use with the environment of :func:`subprocess_env`."""
    global _zygote
    if _zygote is None or _zygote.proc.poll() is not None:
        _zygote = Zygote(subprocess_env(), ROOT)
    return _zygote


def close() -> None:
    global _zygote
    if _zygote is not None:
        _zygote.close()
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
    if os.environ.get(SWITCH) != "0" and zygote().accepts(args, env):
        with open(os.devnull, "r+") as null:
            out = _fd(stdout, 1, null)
            err = out if stderr == subprocess.STDOUT else _fd(stderr, 2, null)
            return zygote().start(args, cwd, env, [null.fileno(), out, err], start_new_session, limit_bytes)

    def file_size_limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.Popen(
        args,
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=stderr,
        start_new_session=start_new_session,
        preexec_fn=file_size_limit if limit_bytes is not None else None,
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
