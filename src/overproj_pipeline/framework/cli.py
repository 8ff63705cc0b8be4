"""Project CLI: Kedro's ``run`` command, with a ``--params`` that takes lists and may be given more than once.

Kedro splits ``--params`` on every comma (kedro issue #2552), so ``--params train.grid.seed=[0,1,2]`` fails, and a
second ``--params`` silently replaces the first. Here commas split items only outside brackets and quotes, every
``--params`` counts, and a key given twice is an error. ``params:`` of ``kedro run --config run.yml`` still works;
``--params`` on the command line overrides its keys one by one. Every other option is Kedro's own.
"""

from __future__ import annotations

from typing import Any

import click
from kedro.framework.cli.project import run as kedro_run
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.framework.config_loader import merge_disjoint, nest_dotted

PARAMS_HELP = (
    "Runtime parameters as key=value items separated by commas, e.g. "
    "--params \"train.epochs=10,train.grid.seed=[0,1,2]\"; commas inside [...] or {...} belong to the value. "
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
    return ParamsOption(["--params"], type=click.UNPROCESSED, multiple=True, default=(), help=PARAMS_HELP,
                        callback=split_params)


def _run_command() -> click.Command:
    """Kedro's ``run`` (same callback and options) with :func:`params_option` as ``--params``."""
    options = [params_option() if p.name == "params" else p for p in kedro_run.params]
    return click.Command(kedro_run.name, callback=kedro_run.callback, params=options, help=kedro_run.help,
                         short_help=kedro_run.short_help, context_settings=kedro_run.context_settings)


@click.group(name="overproj_pipeline")
def cli() -> None:
    """Project commands: ``run`` with list-friendly ``--params``."""


run = _run_command()
cli.add_command(run)
