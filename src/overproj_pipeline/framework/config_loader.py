"""Kedro's OmegaConfigLoader, with parameter overrides that cannot silently do nothing or crash in OmegaConf.

Runtime parameters (``--params``, ``kedro run --config run.yml``, ``KedroSession.create(runtime_params=...)``) and
the files of an env (``--env quick``) are merged into ``conf/base``. Three overrides went wrong there:

- ``train.grid.seed: [0, 1]`` given as a dotted key (as in ``run.yml``) was kept as a new top-level parameter
  named ``"train.grid.seed"`` and changed nothing; dotted keys are now nested, as ``--params`` does.
- a list where conf has a mapping (``--params "train.grid=[]"``, or the other way round) crashed inside
  OmegaConf with ``TypeError: Cannot merge incompatible container types``;
- an empty mapping (``grid: {}`` in an env, ``--params "train.grid={}"``) kept the whole mapping of conf/base,
  since a soft merge of ``{}`` changes nothing.

The last two are now a :class:`ConfigError` naming the key and what to do instead.

A runtime parameter at a top-level key that no parameter file defines (``--params resue=false``, or
``trian.epochs=5``) was added as a new parameter that nothing reads, so the run went on as if it had not been given;
it is now a :class:`ConfigError` that lists the known top-level keys. (A typo below a known key, such as
``train.epoch``, is caught by the block's schema: ``extra="forbid"`` in :mod:`overproj_pipeline.core.config`.)

A fourth went wrong silently: a list given at a key whose conf value is a ``${globals:...}`` list
(``--params train.grid.set=[Set02]`` over ``set: ${globals:sets}``) was merged into the globals themselves, so every
other grid that reads ``${globals:sets}`` took it too. The globals resolver now hands out a copy.
"""

from __future__ import annotations

import copy
from difflib import get_close_matches
from typing import Any

from kedro.config import OmegaConfigLoader
from omegaconf import DictConfig, ListConfig, OmegaConf

from overproj_pipeline.core.config import ConfigError

RUNTIME = "runtime parameter"


class ProjectConfigLoader(OmegaConfigLoader):
    """``OmegaConfigLoader`` with checked parameter overrides (see the module docstring)."""

    def __init__(self, conf_source: str, *args: Any, runtime_params: dict[str, Any] | None = None, **kwargs: Any):
        super().__init__(conf_source, *args, runtime_params=nest_dotted(runtime_params or {}), **kwargs)
        self._parameters: dict[str, Any] | None = None

    def __getitem__(self, key: str) -> Any:
        # Kedro reads, merges and resolves the parameter files again at each look-up (about 1 s of OmegaConf for
        # this project's files), and a `kedro run` looks them up twice: they are read once per loader, and each
        # look-up gets its own copy, as a new read would give.
        if key != "parameters" or key in self.data:
            return super().__getitem__(key)
        if self._parameters is None:
            self._parameters = super().__getitem__(key)
        return copy.deepcopy(self._parameters)

    def _get_globals_value(self, variable: str, *default: Any) -> Any:
        # Kedro returns the globals' own node, and OmegaConf merges an override of an interpolated key into the node
        # the interpolation points at: a copy keeps one block's override out of the globals and the other blocks.
        value = super()._get_globals_value(variable, *default)
        return OmegaConf.to_container(value) if isinstance(value, (DictConfig, ListConfig)) else value

    def _resolve_from_raw_config(self, key: str, base_configs: dict, env_configs: dict, *args: Any) -> dict[str, Any]:
        if key == "parameters" and self.runtime_params:
            check_known_keys([*base_configs.values(), *env_configs.values()], self.runtime_params)
        return super()._resolve_from_raw_config(key, base_configs, env_configs, *args)

    def _merge_and_resolve(self, key: str, config_per_file: dict) -> dict[str, Any]:
        # runtime parameters are merged into the files of base and of the env, one folder at a time
        if key == "parameters" and self.runtime_params and config_per_file:
            files = OmegaConf.to_container(OmegaConf.merge(*config_per_file.values()))
            check_override(files, self.runtime_params, RUNTIME)
        return super()._merge_and_resolve(key, config_per_file)

    def _merge_configs(self, config: dict, env_config: dict, key: str, env_path: str) -> Any:
        if key == "parameters" and str(self.merge_strategy.get(key, "")).lower() == "soft":
            check_override(config, env_config, env_path)
        return super()._merge_configs(config, env_config, key, env_path)


def check_known_keys(files: list, runtime: dict[str, Any]) -> None:
    """A top-level key of the runtime parameters that none of the parameter ``files`` (of base and the env)
    defines is a :class:`ConfigError` listing the known top-level keys."""
    known = sorted({str(k) for conf in files for k in (conf or {})})
    unknown = {str(k): v for k, v in runtime.items() if str(k) not in known}
    if unknown:
        given = ", ".join(path for k, v in unknown.items() for path in _leaves(v, k))
        close = [m for k in unknown for m in get_close_matches(k, known, 1)]
        hint = f"did you mean {', '.join(close)}? " if close else ""
        what = "is not a known top-level parameter" if len(unknown) == 1 else "are not known top-level parameters"
        raise ConfigError(
            f"{RUNTIME} {given}: {', '.join(unknown)} {what} ({hint}check the spelling); known: {', '.join(known)}"
        )


def _leaves(value: Any, path: str) -> list[str]:
    if isinstance(value, dict) and value:
        return [leaf for k, v in value.items() for leaf in _leaves(v, f"{path}.{k}")]
    return [path]


def nest_dotted(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"train.grid.seed": [0, 1]}`` as ``{"train": {"grid": {"seed": [0, 1]}}}``; a key given twice is an error."""
    nested: dict[str, Any] = {}
    for key, value in params.items():
        *parents, leaf = str(key).split(".")
        target, path = nested, prefix
        for part in parents:
            path = f"{path}{part}."
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ConfigError(
                    f"{RUNTIME} {prefix}{key} sets a key below {path[:-1]}, which is also given "
                    f"the value {target!r}; give one of them"
                )
        value = nest_dotted(value, f"{path}{leaf}.") if isinstance(value, dict) and value else value
        if leaf in target:
            if isinstance(target[leaf], dict) and isinstance(value, dict):
                target[leaf] = merge_disjoint(target[leaf], value, f"{path}{leaf}")
                continue
            raise ConfigError(f"{RUNTIME} {path}{leaf} is given twice ({target[leaf]!r} and {value!r}); give it once")
        target[leaf] = value
    return nested


def merge_disjoint(a: dict, b: dict, path: str = "") -> dict:
    """``a`` and ``b`` deep-merged; a key that both set (other than to two mappings) is an error."""
    out = dict(a)
    path = f"{path}." if path else ""
    for key, value in b.items():
        if key in out and isinstance(out[key], dict) and isinstance(value, dict):
            out[key] = merge_disjoint(out[key], value, f"{path}{key}")
        elif key in out:
            raise ConfigError(f"{RUNTIME} {path}{key} is given twice ({out[key]!r} and {value!r}); give it once")
        else:
            out[key] = value
    return out


def check_override(conf: dict, override: dict, source: str, path: str = "") -> None:
    """Raise :class:`ConfigError` where merging ``override`` into ``conf`` would crash or silently change nothing.

    ``source`` is ``RUNTIME`` or the env folder the override comes from.
    """
    for key, new in override.items():
        if not isinstance(conf, dict) or key not in conf:
            continue
        old, where = conf[key], f"{path}{key}"
        if isinstance(new, dict) and isinstance(old, dict):
            if not new and old:
                raise ConfigError(_empty_mapping(source, where))
            check_override(old, new, source, f"{where}.")
        elif isinstance(new, (dict, list)) and isinstance(old, (dict, list)) and type(new) is not type(old):
            raise ConfigError(_clash(source, where, new, old))


def _empty_mapping(source: str, where: str) -> str:
    given = f"{RUNTIME} {where}={{}}" if source == RUNTIME else f"{source}: {where}: {{}}"
    return (
        f"{given} would change nothing (an empty mapping merged into conf keeps every key of {where}); "
        f"set the keys to change instead, e.g. {_example(source, where)}, or remove it"
    )


def _clash(source: str, where: str, new, old) -> str:
    kinds = {dict: "a mapping", list: "a list"}
    given = f"{RUNTIME} {where}={new!r}" if source == RUNTIME else f"{source}: {where}: {new!r}"
    return (
        f"{given} cannot replace {where}, which the parameter files define as {kinds[type(old)]}: overrides "
        f"are merged into conf, and {kinds[type(new)]} does not merge with {kinds[type(old)]}. "
        f"Set single keys instead, e.g. {_example(source, where)}, or change {where} in the parameter files"
    )


def _example(source: str, where: str) -> str:
    key = f"{where}.seed" if where.endswith("grid") else f"{where}.<key>"
    return f"--params {key}=[0,1]" if source == RUNTIME else f"{key}: [0, 1]"
