"""Parameters available while pipelines are being constructed."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

_PARAMETERS: dict[str, Any] | None = None


def set_parameters(params: dict[str, Any] | None) -> None:
    """Remember the parameters of the current Kedro context (``None`` forgets them)."""
    global _PARAMETERS
    _PARAMETERS = None if params is None else dict(params)


def parameters() -> dict[str, Any]:
    """The current run's parameters, or those of ``conf/`` (base + ``$KEDRO_ENV`` or local)."""
    if _PARAMETERS is not None:
        return _PARAMETERS
    from kedro.config import OmegaConfigLoader

    from overproj_pipeline.settings import CONFIG_LOADER_ARGS

    loader = OmegaConfigLoader(
        conf_source=str(Path.cwd() / "conf"),
        env=os.environ.get("KEDRO_ENV"),
        **CONFIG_LOADER_ARGS,
    )
    return dict(loader["parameters"])
