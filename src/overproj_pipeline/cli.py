"""Project CLI: Kedro's ``run`` command, with a ``--params`` that takes lists and may be given more than once.

Kedro splits ``--params`` on every comma (kedro issue #2552), so ``--params train.grid.seed=[0,1,2]`` fails, and a
second ``--params`` silently replaces the first. Here commas split items only outside brackets and quotes, every
``--params`` counts, and a key given twice is an error. ``params:`` of ``kedro run --config run.yml`` still works;
``--params`` on the command line overrides its keys one by one.

A project error (a bad parameter, missing or corrupt data, a tracking store that cannot be reached or written) ends
the run with its message in at most five lines and exit status 1, not Kedro's 250-line traceback; ``--traceback``
or ``OVERPROJ_TRACEBACK=1`` shows the traceback (see :func:`project_error`). ``--pipelines`` names are checked
before the session starts. Every other option is Kedro's own.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

import click
from kedro.framework.cli.project import run as kedro_run
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.framework.config_loader import merge_disjoint, nest_dotted

PARAMS_HELP = (
    "Runtime parameters as key=value items separated by commas, e.g. "
    '--params "train.epochs=10,train.grid.seed=[0,1,2]"; commas inside [...] or {...} belong to the value. '
    "May be given more than once; a key must not be given twice. Overrides params of --config one key at a time."
)


class ParamsOption(click.Option):
    """A repeatable option whose ``--config`` default (a mapping or a string) is one value, not an iterable."""

    def type_cast_value(self, ctx: click.Context, value: Any) -> Any:
        if isinstance(value, (dict, str)):
            return (value,)
        return super().type_cast_value(ctx, value)


def split_params(ctx: click.Context, param: click.Parameter, values: tuple) -> dict[str, Any]:
    """The runtime parameters of every ``--params``, over those of ``--config`` (nested mappings)."""
    from_file = (ctx.default_map or {}).get(param.name)
    given = () if from_file is not None and tuple(values) == (from_file,) else tuple(values)
    try:
        base = parse_params((from_file,)) if from_file is not None else {}
        return _override(base, parse_params(given))
    except ConfigError as err:
        raise click.BadParameter(str(err), ctx, param) from None


def parse_params(values: tuple) -> dict[str, Any]:
    """Nested parameters from ``key=value`` strings and mappings; a key given twice is a :class:`ConfigError`."""
    params: dict[str, Any] = {}
    for value in values:
        if isinstance(value, dict):
            params = merge_disjoint(params, nest_dotted(value))
            continue
        for item in split_items(str(value)):
            key, equals, val = item.partition("=")
            if not equals or not key.strip():
                raise ConfigError(f"item {item!r} must be key=value with a non-empty key")
            try:
                parsed = OmegaConf.to_container(OmegaConf.from_dotlist([f"{key.strip()}={val}"]))
            except OmegaConfBaseException as err:
                raise ConfigError(f"item {item!r}: {err}") from None
            params = merge_disjoint(params, parsed)
    return params


def split_items(value: str) -> list[str]:
    """``value`` split on the commas outside brackets and quotes (blank items dropped)."""
    items, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(value):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
            if depth < 0:
                raise ConfigError(f"unbalanced {ch!r} at position {i} of {value!r}")
        elif ch == "," and depth == 0:
            items.append(value[start:i])
            start = i + 1
    if depth or quote:
        raise ConfigError(f"unclosed {'quote' if quote else 'bracket'} in {value!r}")
    items.append(value[start:])
    return [item.strip() for item in items if item.strip()]


def _override(base: dict, new: dict) -> dict:
    out = dict(base)
    for key, value in new.items():
        both = isinstance(out.get(key), dict) and isinstance(value, dict)
        out[key] = _override(out[key], value) if both else value
    return out


def params_option() -> ParamsOption:
    return ParamsOption(
        ["--params"], type=click.UNPROCESSED, multiple=True, default=(), help=PARAMS_HELP, callback=split_params
    )


TRACEBACK_ENV = "OVERPROJ_TRACEBACK"
TRACEBACK_HELP = (
    f"Show the full traceback of a project error (bad parameter, missing data, ...) instead of its "
    f"message alone; the same as {TRACEBACK_ENV}=1."
)
MESSAGE_LINES = 4  # of the error message; one more line says how to see the traceback
STORE_FULL = ("database or disk is full", "disk I/O error")  # SQLite's words for a store that cannot grow


def project_error(err: BaseException) -> str | None:
    """The message to show for ``err`` without a traceback, or ``None`` where it is not a project error.

    Walks ``err`` and its ``__cause__`` / ``__context__`` chain (Kedro wraps errors of datasets and hooks) for
    the first of: an error class of this project (:class:`~overproj_pipeline.core.config.ConfigError`,
    ``DataError`` and the like, all defined in ``overproj_pipeline``); a Kedro ``DatasetError`` or a
    ``ConnectionError`` raised by this project's code (a missing or corrupt file, an unreachable server); an SQLite
    tracking store that cannot grow (its file is named).
    """
    from kedro.io import DatasetError

    seen, todo = set(), [err]
    while todo:
        e = todo.pop(0)
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if type(e).__module__.startswith("overproj_pipeline.") and isinstance(e, Exception):
            return str(e)
        if isinstance(e, (DatasetError, ConnectionError)) and _raised_by_project(e):
            return str(e)
        full = next((words for words in STORE_FULL if words in str(e)), None)
        if full:
            return _store_full(full, e)
        todo += [e.__cause__, e.__context__]
    return None


def _raised_by_project(err: BaseException) -> bool:
    modules = _modules(err)
    return bool(modules) and modules[-1].startswith("overproj_pipeline.")


def _store_full(words: str, err: BaseException) -> str:
    if any("optuna" in name for name in _modules(err)):
        store = "the sweep's Optuna storage (sweep.storage)"
    else:
        uri = sys.modules["mlflow"].get_tracking_uri() if "mlflow" in sys.modules else ""
        store = f"the MLflow store {uri.removeprefix('sqlite:///') or '(unknown)'}"
    return (
        f"{store} could not be written (SQLite: {words}): its disk is full, or a file size limit (`ulimit -f`) "
        "keeps the file from growing; free space or raise the limit, then run again"
    )


def _modules(err: BaseException) -> list[str]:
    """The modules of the frames that ``err`` passed through."""
    names, tb = [], err.__traceback__
    while tb is not None:
        names.append(str(tb.tb_frame.f_globals.get("__name__", "")))
        tb = tb.tb_next
    return names


def show_traceback(flag: bool) -> bool:
    return flag or os.environ.get(TRACEBACK_ENV, "").strip().lower() not in ("", "0", "false", "no")


def short_message(message: str) -> str:
    """``Error: <message>`` in at most :data:`MESSAGE_LINES` lines, and how to see the traceback."""
    lines = message.strip().splitlines() or ["(no message)"]
    if len(lines) > MESSAGE_LINES:
        lines = [*lines[: MESSAGE_LINES - 1], f"... and {len(lines) - MESSAGE_LINES + 1} more lines"]
    return "\n".join(
        [f"Error: {lines[0]}", *lines[1:], f"(a project error; --traceback or {TRACEBACK_ENV}=1 shows the traceback)"]
    )


def check_pipelines(pipeline: str | None, pipelines: list[str] | None) -> None:
    """A name of ``--pipelines`` (or ``--pipeline``) that is not registered is a :class:`ConfigError` that lists
    the registered ones (Kedro's own error is about a module it could not import)."""
    from overproj_pipeline.pipeline_registry import registered_names

    known = registered_names()
    unknown = [name for name in ([pipeline] if pipeline else list(pipelines or [])) if name not in known]
    if unknown:
        raise ConfigError(
            f"--pipelines: no pipeline named {', '.join(map(repr, unknown))}; registered: {', '.join(known)}"
        )


class _NoTraceback(logging.Filter):
    """Keeps a log record's message and drops its traceback (MLflow logs one for every SQL error it re-raises)."""

    def filter(self, record: logging.LogRecord) -> bool:
        record.exc_info, record.exc_text = None, None
        return True


QUIET_LOGGERS = ("mlflow.store.db.utils",)  # their errors are re-raised, and reported once, below


def run_callback(traceback: bool = False, **kwargs: Any) -> Any:
    """Kedro's ``run``, with project errors as short messages (:func:`project_error`) and exit status 1."""
    if not show_traceback(traceback):
        for name in QUIET_LOGGERS:
            logging.getLogger(name).addFilter(_NoTraceback())
    try:
        check_pipelines(kwargs.get("pipeline"), kwargs.get("pipelines"))
        return kedro_run.callback(**kwargs)
    except Exception as err:
        message = project_error(err)
        if message is None or show_traceback(traceback):
            raise
        click.echo(short_message(message), err=True)
        sys.exit(1)


def _run_command() -> click.Command:
    """Kedro's ``run`` (same options) with :func:`params_option` as ``--params``, ``--traceback``, and
    :func:`run_callback`."""
    options = [params_option() if p.name == "params" else p for p in kedro_run.params]
    options.append(click.Option(["--traceback"], is_flag=True, default=False, help=TRACEBACK_HELP))
    return click.Command(
        kedro_run.name,
        callback=run_callback,
        params=options,
        help=kedro_run.help,
        short_help=kedro_run.short_help,
        context_settings=kedro_run.context_settings,
    )


@click.group(name="overproj_pipeline")
def cli() -> None:
    """Project commands: ``run`` with list-friendly ``--params``."""


run = _run_command()
cli.add_command(run)
