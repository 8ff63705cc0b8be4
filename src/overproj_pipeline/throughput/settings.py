"""The ``throughput`` block: backends, batch sizes, threads, compile / ONNX / serve options, validated."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, create_model, model_validator
from pydantic_core import PydanticCustomError

from overproj_pipeline.core.config import Int, Positive, Strict, validate
from overproj_pipeline.core.experiment import AXES

CPU_BACKENDS = ("torch_eager", "torch_compile", "onnxruntime", "onnxruntime_chunked")
CUDA_BACKENDS = ("cuda_eager", "cuda_compile")
SERVE = "mlflow_serve"
Backend = Literal[CPU_BACKENDS + CUDA_BACKENDS]  # type: ignore[valid-type]
Count = Annotated[Int, Field(ge=1)]
OPT_LEVELS = {
    "disable": "ORT_DISABLE_ALL",
    "basic": "ORT_ENABLE_BASIC",
    "extended": "ORT_ENABLE_EXTENDED",
    "all": "ORT_ENABLE_ALL",
}

_as_list = BeforeValidator(lambda v: v if v is None or isinstance(v, list) else [v])
Where = create_model(
    "ThroughputWhere",
    __base__=Strict,
    __module__=__name__,  # one value or a list per axis
    **{a.name: (Annotated[list[a.kind] | None, _as_list], None) for a in AXES},
)


class Compile(Strict):
    """``torch.compile`` arguments; ``options`` are Inductor settings (``torch._inductor.config``) in force while it
    compiles (``freezing`` must be: passed as ``torch.compile(options=...)`` it does not fold the weights)."""

    mode: str | None = None
    options: dict[str, Any] = {"freezing": True}
    dynamic: bool = False

    @model_validator(mode="after")
    def _known_options(self):
        import torch._inductor.config as inductor

        unknown = sorted(k for k in self.options if not hasattr(inductor, k))
        if unknown:
            raise PydanticCustomError(
                "at_key",
                "{problem}",
                {
                    "key": "options",
                    "problem": (f"names unknown Inductor setting(s) {unknown} (see torch._inductor.config)"),
                },
            )
        return self


class Onnx(Strict):
    opset: Annotated[Int, Field(ge=9, le=20)] = 17
    optimization: Literal[tuple(OPT_LEVELS)] = "all"  # type: ignore[valid-type]
    spinning: bool = False  # ORT's intra-op threads spin while idle (costly beside other processes)
    chunk: Count = 4096  # onnxruntime_chunked: rows per run (the hidden activations stay in the core's cache)
    atol: Positive = 1e-5


class Serve(Strict):
    enabled: bool = True
    requests: Count = 200
    sizes: Annotated[list[Count], Field(min_length=1)] = [1, 1000]
    threads: Count = 1
    startup_timeout_s: Positive = 180.0


class Throughput(Strict):
    """The ``throughput`` parameter block."""

    where: Where = Where(
        set="Set01",
        mode="both_dev",
        arch=["XS", "S", "M", "L", "XL"],
        transform=True,
        seed=0,
        loss="mse",
        batch_norm=False,
        dropout=0.0,
    )
    backends: Annotated[list[Backend], Field(min_length=1)] = list(CPU_BACKENDS + CUDA_BACKENDS)
    batch_sizes: Annotated[list[Count], Field(min_length=1)] = [1, 16, 256, 4096, 65536]
    threads: Annotated[list[Count], Field(min_length=1)] = [1, 2]
    warmup: Annotated[Int, Field(ge=0)] = 10
    iterations: Count = 100
    rounds: Count = 1  # backends take turns this many times per cell (they share the machine's load)
    compile: Compile = Compile()
    onnx: Onnx = Onnx()
    serve: Serve = Serve()

    @model_validator(mode="after")
    def _distinct(self):
        for key in ("backends", "batch_sizes", "threads"):
            values = getattr(self, key)
            if len(set(values)) < len(values):
                raise PydanticCustomError("at_key", "{problem}", {"key": key, "problem": f"repeats a value: {values}"})
        return self


def config(params: Mapping | None) -> Throughput:
    return validate(Throughput, params or {}, "throughput")
