"""Validation of YAML parameters, with errors that name the key path.

Example message: ``simulate.sets.Set03.camera.hfov_deg must be less than 180, got 190``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from overproj_pipeline.simulation import MODES

M = TypeVar("M", bound=BaseModel)

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Share = Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]
Mode = Literal["no_dev", "bbox_dev", "proj_dev", "both_dev"]


class ConfigError(ValueError):
    """An invalid parameter; the message names its key path and what was expected."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Camera(Strict):
    hfov_deg: Annotated[float, Field(gt=0, lt=180)]
    width: Annotated[int, Field(gt=0)]
    height: Annotated[int, Field(gt=0)]
    k1: Finite
    k2: Finite
    position: Annotated[list[Finite], Field(min_length=3, max_length=3)]
    roll_deg: Finite
    pitch_deg: Finite
    yaw_deg: Finite


class ObjectSize(Strict):
    width: Positive
    height: Positive
    length: Positive


class _Range(Strict):
    min: Finite
    max: Finite

    @model_validator(mode="after")
    def _ordered(self):
        if self.min >= self.max:
            raise ValueError(f"min ({self.min}) must be below max ({self.max})")
        return self


class StepRange(_Range):
    step: Positive


class CountRange(_Range):
    count: Annotated[int, Field(ge=2)]


class RotationRange(Strict):
    min: Finite
    max: Finite

    @model_validator(mode="after")
    def _ordered(self):
        if self.min > self.max:
            raise ValueError(f"min ({self.min}) must not exceed max ({self.max})")
        return self


class Grid(Strict):
    x: StepRange
    height: StepRange
    z: CountRange
    rot_deg: RotationRange

    @model_validator(mode="after")
    def _positive_depth(self):
        if self.z.min <= 0:
            raise ValueError(f"z.min must be > 0 (log-spaced depths), got {self.z.min}")
        return self


class Sigma(Strict):
    bbox: Annotated[float, Field(ge=0, allow_inf_nan=False)]
    proj: Annotated[float, Field(ge=0, allow_inf_nan=False)]


class Split(Strict):
    train: Share
    val: Share
    test: Share

    @model_validator(mode="after")
    def _total(self):
        total = self.train + self.val + self.test
        if total > 1:
            raise ValueError(f"train + val + test must not exceed 1, got {total:g}")
        return self


class SimSet(Strict):
    camera: Camera
    object: ObjectSize
    grid: Grid
    sigma: Sigma
    split: Split


class Simulate(Strict):
    seed: Annotated[int, Field(ge=0)]
    modes: Annotated[list[Mode], Field(min_length=1)] = list(MODES)
    generate: list[str] | None = None
    preview_frames: Annotated[int, Field(ge=0, le=100)] = 4
    sets: dict[str, SimSet]

    @model_validator(mode="after")
    def _known_sets(self):
        unknown = sorted(set(self.generate or []) - set(self.sets))
        if unknown:
            raise ValueError(f"generate names unknown set(s) {unknown}; known: {sorted(self.sets)}")
        return self

    def selected_sets(self) -> list[str]:
        """The set names to generate (all defined sets unless ``generate`` lists some)."""
        return list(self.generate) if self.generate else list(self.sets)


def validate(model: type[M], data: Any, prefix: str) -> M:
    """Parse ``data`` into ``model`` or raise :class:`ConfigError` naming every bad key."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError("\n".join(_describe(e, prefix) for e in err.errors())) from None


def _describe(error: dict, prefix: str) -> str:
    path = ".".join([prefix, *(str(p) for p in error["loc"])])
    msg = error["msg"]
    if error["type"] == "extra_forbidden":
        return f"{path} is not a known parameter (check its spelling)"
    if error["type"] == "missing":
        return f"{path} is missing"
    msg = msg.replace("Input should be", "must be").replace("Value error, ", "")
    return f"{path} {msg}, got {error.get('input')!r}"


__all__ = ["ConfigError", "Simulate", "SimSet", "validate", "MODES"]
