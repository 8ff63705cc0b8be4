"""A process that has imported what a ``kedro`` command imports, and forks a child for each command the tests run.

Each ``kedro`` process the tests start used to spend most of its CPU time importing torch, MLflow, SQLAlchemy,
Kedro and this package (about 7 of 15 s of a ``kedro run`` that fails at once, on this project's 2 cores). The
zygote imports them once per test worker. A command it runs is a forked child: a process of its own, with its own
pid, working folder, environment, arguments, standard streams and exit status, which a signal ends as it would end
the real command. Nothing runs in the zygote but imports, so each child starts from the state a fresh process has
after its imports.

A command is forked only where that is the same as starting it: a ``kedro`` command or ``python -m kedro``, and
an environment that differs from the zygote's in none of the variables
read at import time (only :data:`CALL_TIME` may differ). Any other command starts as usual
(tests/helpers/commands.py). What the imports decide from the working folder and standard output (Kedro's logging
file, whether stdout is a terminal) each child decides again (:func:`_decide_again`).

One difference remains, and no test reads it: a warning that an import shows (MLflow's about type hints, for
example) is in the zygote's log, not in each forked command's output.
"""

from __future__ import annotations

import atexit
import json
import os
import select
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
import types
from pathlib import Path

# read when the command runs, not when it imports: they may differ between the zygote and a forked command
CALL_TIME = frozenset({"OVERPROJ_PROGRESS_S", "COLUMNS", "LINES", "MLFLOW_TRACKING_URI", "PYTEST_CURRENT_TEST"})
# ``python -m`` modules that may be forked (a name ending in . stands for the modules under it). Not the project's
# tools: a fresh ``python -m overproj_pipeline.tools.bench`` never imports Kedro, so its logging is not Kedro's.
MODULES = ("kedro",)
PRELOAD = (  # in the order a `kedro run` imports them
    "kedro.framework.cli",
    "overproj_pipeline.settings",  # (the package first: it sets the CPU policy and numerics before torch loads)
    "overproj_pipeline.pipeline_registry",
    "overproj_pipeline.cli",
    "kedro.framework.session",
    "mlflow.store.tracking.sqlalchemy_store",
    # imported by this package only where they are used (seconds each): by the runs that draw figures, measure
    # zones (scipy.stats), sweep (optuna) or run on Dask
    "scipy.stats",
    "matplotlib.figure",
    "matplotlib.backends.backend_agg",
    "optuna",
    "distributed",
)


# --- the zygote ----------------------------------------------------------------------------------------------------


def _preload() -> None:
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    # The first model a process logs has MLflow map every installed module to its distribution (2-3 s, cached in
    # the process). No public API builds that map, so the zygote calls the function that logging calls first.
    from mlflow.utils import requirements_utils

    requirements_utils._init_packages_to_modules_map()


# native threads that survive a fork: jemalloc (pyarrow's allocator, loaded by pandas) forks safely, with its own
# fork handlers; any other thread in the zygote could hold a lock that stays held in the child
FORK_SAFE_THREADS = {"jemalloc_bg_thd"}


def _threads() -> list[str]:
    """The names of this process's threads other than the main one and :data:`FORK_SAFE_THREADS`."""
    tasks = [t for t in os.listdir("/proc/self/task") if int(t) != os.getpid()]
    names = [Path(f"/proc/self/task/{t}/comm").read_text().strip() for t in tasks]
    return [n for n in names if n not in FORK_SAFE_THREADS]


def serve(path: str, parent: int) -> None:
    """Answer fork requests on the Unix socket ``path`` until process ``parent`` is gone."""
    _preload()
    if _threads():
        raise SystemExit(f"zygote: threads {_threads()} after the imports; a fork could inherit their locks")
    started = dict(os.environ)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    server.bind(path)
    server.listen(16)
    selector = selectors.DefaultSelector()
    selector.register(server, selectors.EVENT_READ)
    selector.register(wake_r, selectors.EVENT_READ)
    waiting: dict[int, socket.socket] = {}
    while os.getppid() == parent:
        for key, _ in selector.select(timeout=1.0):
            if key.fileobj is server:
                conn, _ = server.accept()
                pid = _fork(conn, started, close=(server, wake_r, wake_w))
                if pid is not None:
                    waiting[pid] = conn
            else:
                while True:
                    try:
                        if not os.read(wake_r, 512):
                            break
                    except BlockingIOError:
                        break
        _reap(waiting)
    for pid in waiting:  # the tests are gone: so are their commands
        os.kill(pid, signal.SIGKILL)


def _reap(waiting: dict[int, socket.socket]) -> None:
    while waiting:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        conn = waiting.pop(pid, None)
        if conn is not None:
            try:
                conn.sendall(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}).encode() + b"\n")
            except OSError:
                pass
            conn.close()


def _fork(conn: socket.socket, started: dict, close) -> int | None:
    message, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
    request = json.loads(message)
    pid = os.fork()
    if pid == 0:
        try:
            for f in close:
                f.close() if hasattr(f, "close") else os.close(f)
            conn.close()
            _child(request, fds, started)
        finally:
            os._exit(70)  # _child exits itself; this is only reached if setting up the child failed
    for fd in fds:
        os.close(fd)
    conn.sendall(json.dumps({"pid": pid}).encode() + b"\n")
    return pid


def _child(request: dict, fds: list[int], started: dict) -> None:
    signal.set_wakeup_fd(-1)
    for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if request["new_session"]:
        os.setsid()
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
    for fd in fds:
        if fd > 2:
            os.close(fd)
    if request["limit_bytes"] is not None:
        limit_file_size(request["limit_bytes"])
    os.chdir(request["cwd"])
    env = {**os.environ, **{k: v for k, v in request["env"].items() if k in CALL_TIME}}
    for key in CALL_TIME - set(request["env"]):
        env.pop(key, None)
    os.environ.clear()
    os.environ.update(env)
    argv = request["argv"]
    code = 0
    _decide_again()
    try:
        if argv[0] == "kedro":
            script = shutil.which("kedro", path=env.get("PATH"))
            sys.argv = [script, *argv[1:]]
            sys.path[0] = str(Path(script).parent)
            _as_main(script)
            from kedro.framework.cli import main

            main()
        else:  # [python, -m, module, *args]
            import runpy

            sys.argv = [argv[2], *argv[3:]]
            sys.path[0] = request["cwd"]
            runpy.run_module(argv[2], run_name="__main__", alter_sys=True)
    except SystemExit as stop:
        code = _exit_code(stop.code)
    except BaseException:
        traceback.print_exc()
        code = 1
    try:
        atexit._run_exitfuncs()  # what the interpreter runs at exit; os._exit below would skip it
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def _decide_again() -> None:
    """What the imports decided from the process's standard output, working folder and environment, decided again
    for the child's: whether stdout is a terminal (``log_output``), and Kedro's logging configuration, which Kedro
    reads from ``conf/logging.yml`` of the working folder (or ``KEDRO_LOGGING_CONFIG``) when it is imported."""
    import importlib

    from kedro.framework import project

    from overproj_pipeline.framework import log_output

    importlib.reload(log_output)
    project.LOGGING.__init__()


def limit_file_size(limit_bytes: int) -> None:
    """`ulimit -f` in this process: a write past ``limit_bytes`` fails with EFBIG (SIGXFSZ ignored)."""
    import resource

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))


def _as_main(script: str) -> None:
    """``__main__`` as the console script's (worker processes started with ``spawn`` import it again)."""
    main = types.ModuleType("__main__")
    main.__file__ = script
    sys.modules["__main__"] = main


def _exit_code(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


# --- the tests' side -----------------------------------------------------------------------------------------------


class Zygote:
    """One zygote process (started on first use), and the address its socket listens on."""

    def __init__(self, env: dict[str, str], cwd: Path):
        self.env = dict(env)
        self.forked: list[ForkedProcess] = []
        folder = tempfile.mkdtemp(prefix="zygote-")
        self.path = os.path.join(folder, "socket")
        self.log = open(os.path.join(folder, "zygote.log"), "w+")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.helpers.zygote", self.path, str(os.getpid())],
            cwd=cwd,
            env=self.env,
            stdin=subprocess.DEVNULL,
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 300
        while not os.path.exists(self.path):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.log.seek(0)
                raise RuntimeError(f"the zygote did not start (rc {self.proc.poll()}):\n{self.log.read()[-3000:]}")
            time.sleep(0.05)

    def accepts(self, argv: list[str], env: dict[str, str]) -> bool:
        """Whether forking ``argv`` with ``env`` is the same as starting it."""
        module = argv[:2] == [sys.executable, "-m"] and len(argv) > 2
        module = module and any(argv[2] == m or (m.endswith(".") and argv[2].startswith(m)) for m in MODULES)
        if not (argv[:1] == ["kedro"] or module):
            return False
        keys = (set(env) | set(self.env)) - CALL_TIME
        return all(env.get(k) == self.env.get(k) for k in keys)

    def start(self, argv, cwd, env, fds, new_session=False, limit_bytes=None) -> ForkedProcess:
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        conn.connect(self.path)
        request = {
            "argv": list(argv),
            "cwd": str(cwd),
            "env": env,
            "new_session": new_session,
            "limit_bytes": limit_bytes,
        }
        socket.send_fds(conn, [json.dumps(request).encode()], fds)
        reply = conn.makefile("rb")
        forked = ForkedProcess(list(argv), int(json.loads(reply.readline())["pid"]), conn, reply)
        self.forked.append(forked)
        return forked

    def running(self) -> bool:
        """Whether a command this zygote forked may still run (one nobody waited for counts as running)."""
        self.forked = [f for f in self.forked if f.poll() is None]
        return bool(self.forked) and self.proc.poll() is None

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self.log.close()
        shutil.rmtree(os.path.dirname(self.path), ignore_errors=True)


class ForkedProcess:
    """A command forked by the zygote, as much of :class:`subprocess.Popen` as the tests use."""

    def __init__(self, args, pid: int, conn: socket.socket, reply):
        self.args, self.pid, self._conn, self._reply = args, pid, conn, reply
        self.returncode: int | None = None

    def poll(self) -> int | None:
        return self.wait(0) if self.returncode is None and self._ready(0) else self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            if not self._ready(timeout):
                raise subprocess.TimeoutExpired(self.args, timeout)
            line = self._reply.readline()
            if not line:
                raise RuntimeError(f"the zygote ended before command {self.args} did")
            self.returncode = int(json.loads(line)["returncode"])
            self._reply.close()
            self._conn.close()
        return self.returncode

    def _ready(self, timeout: float | None) -> bool:
        return bool(select.select([self._conn], [], [], timeout)[0])

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def probe(sleep: float) -> None:
    """``python -m tests.helpers.zygote --probe [SECONDS]``: print what the process sees (a test of the zygote's
    children), then sleep."""
    print(json.dumps({"pid": os.getpid(), "cwd": os.getcwd(), "argv": sys.argv, "env": dict(os.environ)}), flush=True)
    time.sleep(sleep)


if __name__ == "__main__":
    if sys.argv[1] == "--probe":
        probe(float(sys.argv[2]) if len(sys.argv) > 2 else 0.0)
    else:
        serve(sys.argv[1], int(sys.argv[2]))
