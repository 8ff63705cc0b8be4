"""Validation of YAML parameters, with errors that name the key path.

Example message: ``simulate.sets.Set03.camera.hfov_deg must be less than 180, got 190``.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from overproj_pipeline.core.simulation import MODES

M = TypeVar("M", bound=BaseModel)

# Strict numbers: YAML `true` or "1280" is an error, not 1 or 1280; an int is accepted where a float is expected.
Int = Annotated[int, Field(strict=True)]
Float = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[Float, Field(gt=0)]
Finite = Float
Share = Annotated[Float, Field(gt=0, le=1)]
Mode = Literal[MODES]  # type: ignore[valid-type]
MAX_SEED = 2**32 - 1  # the range every seed's user takes (torch, NumPy, Optuna's samplers: NumPy's RandomState)


def _seed_in_range(value: int) -> int:
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"must be a seed from 0 to {MAX_SEED} (2**32 - 1)")
    return value


Seed = Annotated[Int, AfterValidator(_seed_in_range)]  # every seed of the parameters


class ConfigError(ValueError):
    """An invalid parameter; the message names its key path and what was expected."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Camera(Strict):
    hfov_deg: Annotated[Float, Field(gt=0, lt=180)]
    width: Annotated[Int, Field(gt=0)]
    height: Annotated[Int, Field(gt=0)]
    k1: Finite
    k2: Finite
    position: Annotated[list[Finite], Field(min_length=3, max_length=3)]
    roll_deg: Finite
    pitch_deg: Finite
    yaw_deg: Finite

    @model_validator(mode="after")
    def _invertible_distortion(self):
        problem = distortion_problem(self.k1, self.k2)
        if problem:
            # blame k2 when k1 alone would be fine
            key = "k2" if self.k2 and distortion_problem(self.k1, 0.0) is None else "k1"
            raise PydanticCustomError("at_key", "{problem}", {"key": key, "problem": problem})
        return self


CORNER = math.sqrt(2.0)  # distorted radius of the image corner (u = v = 1)
MAX_R = 2.0  # validity limit r^2 < 4 (geometry.MAX_R2)


def distortion_problem(k1: float, k2: float) -> str | None:
    """Why the radial map g(r) = r (1 + k1 r^2 + k2 r^4) cannot be inverted over the image, or ``None``.

    r is the undistorted radius in the units u = (px - cx)/cx, v = (py - cy)/cy; the image corner is at distorted
    radius sqrt(2). "Up to the image corner" is the undistorted range [0, R), where R is the first r > 0 with
    g(r) = sqrt(2), or the validity limit 2 if g stays below sqrt(2) on [0, 2). Required: g' > 0 on [0, R)
    (strictly increasing, so each pixel up to the corner has one undistorted radius there) and no second
    r in (R, 2) with g(r) = sqrt(2) (g must not fold back into the image beyond R, where points are still valid:
    their factor sqrt(2)/r > 0.5).
    """
    crossings = _roots_in([k2, 0.0, k1, 0.0, 1.0, -CORNER], 0.0, MAX_R)
    reach = crossings[0] if crossings else MAX_R
    # g'(r) = 1 + 3 k1 r^2 + 5 k2 r^4 as a polynomial in s = r^2; g'(0) = 1 > 0
    turns = _roots_in([5.0 * k2, 3.0 * k1, 1.0], 0.0, reach * reach, closed=False)
    if turns:
        r = math.sqrt(turns[0])
        return (
            f"(k1={k1:g}, k2={k2:g}) makes the radial distortion r(1 + k1 r^2 + k2 r^4) stop increasing at "
            f"undistorted radius {r:.3g}, before it reaches the image corner (radius sqrt(2) in units of the "
            "half-width/half-height), so it cannot be inverted; use a milder distortion (e.g. |k1| <= 0.08)"
        )
    if len(crossings) > 1:
        return (
            f"(k1={k1:g}, k2={k2:g}) makes the radial distortion r(1 + k1 r^2 + k2 r^4) fold back into the "
            f"image at undistorted radius {crossings[1]:.3g} < 2, so image points have two undistorted "
            "positions; use a milder distortion"
        )
    return None


def _roots_in(coeffs: list[float], low: float, high: float, closed: bool = True) -> list[float]:
    """Sorted real roots of a polynomial (highest power first) in (low, high) (or (low, high] if closed)."""
    roots = np.roots(np.trim_zeros(np.asarray(coeffs, dtype=float), "f"))
    real = roots[np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots))].real
    keep = (real > low) & ((real <= high) if closed else (real < high))
    return sorted(float(r) for r in real[keep])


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
    count: Annotated[Int, Field(ge=2)]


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
    bbox: Annotated[Float, Field(ge=0)]
    proj: Annotated[Float, Field(ge=0)]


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
    seed: Seed
    modes: Annotated[list[Mode], Field(min_length=1)] = list(MODES)
    generate: list[str] | None = None
    preview_frames: Annotated[Int, Field(ge=0, le=100)] = 4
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
    if error["type"] == "at_key":  # a model-level check that names one of its keys
        return f"{path}.{error['ctx']['key']} {msg}"
    if error["type"] == "too_short" and error["ctx"].get("min_length") == 1:
        return f"{path} must not be empty, got {error.get('input')!r}"
    if error["type"] == "extra_forbidden":
        return f"{path} is not a known parameter (check its spelling)"
    if error["type"] == "missing":
        return f"{path} is missing"
    msg = msg.replace("Input should be", "must be").replace("Value error, ", "")
    return f"{path} {msg}, got {error.get('input')!r}"


__all__ = ["ConfigError", "Simulate", "SimSet", "distortion_problem", "validate", "MODES"]


def known_sets(simulate: dict, annotation_sets: list[str] | None) -> list[str]:
    """Simulated sets plus annotation sets read from the public JSON format."""
    return list(simulate.get("sets", {})) + list(annotation_sets or [])
