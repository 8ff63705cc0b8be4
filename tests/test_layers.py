"""The package's layers, from its source (``ast``, no import): the core imports no framework and no upper layer, and
no module imports one of a higher layer or sits in an import cycle. Lazy imports (inside functions) count."""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

import pytest

from tests.helpers import ROOT
from tests.helpers.imports import (
    allowed_edges_missing,
    cycle_findings,
    cycles,
    forbidden_findings,
    imports_of,
    layer_findings,
    modules_of,
)

SRC, PACKAGE = ROOT / "src", "overproj_pipeline"

# Low to high: a module may import its own layer and lower ones.
LAYERS = [
    "core",
    "fitting",
    "tracking",
    "tuning",
    "throughput",
    "reporting",
    "framework",
    "pipelines",
    "project",
    "tools",
]
# Kedro's fixed files, directly in the package (cli.py: the project's commands, which Kedro looks for there): the
# "project" layer, above pipelines/ and below tools/.
ENTRY_POINTS = {
    **{f"{PACKAGE}{name}": "project" for name in ("", ".__main__", ".settings", ".pipeline_registry", ".cli")},
    f"{PACKAGE}.serving": "tracking",  # the served model, at the import path that every logged model uses
}
# What the core never imports, even lazily: the frameworks (Kedro and its plugins, MLflow, Optuna, Dask).
FRAMEWORKS = {
    "kedro",
    "kedro_datasets",
    "kedro_mlflow",
    "kedro_viz",
    "kedro_telemetry",
    "mlflow",
    "optuna",
    "dask",
    "distributed",
}

# Intended exceptions, as (importer, imported) with the reason beside each; an edge listed here is left out of both
# the cycle and the layer checks. Keep it empty: each entry is a debt.
ALLOWED: dict[tuple[str, str], str] = {}


def _fail_on(title: str, lines: list[str]) -> None:
    if lines:
        pytest.fail(f"{title} ({len(lines)}):\n" + "\n".join(lines), pytrace=False)


def test_core_imports_no_framework_and_no_upper_layer():
    _fail_on(
        "core/ imports only itself, the standard library and numerical libraries",
        forbidden_findings(SRC, PACKAGE, "core", FRAMEWORKS),
    )


def test_no_import_cycle():
    _fail_on("import cycles", cycle_findings(SRC, PACKAGE, ALLOWED))


def test_no_upward_import():
    _fail_on(
        f"upward imports (layers, low to high: {' < '.join(LAYERS)})",
        layer_findings(SRC, PACKAGE, LAYERS, ENTRY_POINTS, ALLOWED),
    )


def test_the_allow_list_is_current():
    assert not allowed_edges_missing(SRC, PACKAGE, ALLOWED), "ALLOWED lists imports that are gone: drop them"


# --- the checks can fail ------------------------------------------------------------------------------------------


def _package(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / "fake" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


FAKE = {
    "__init__.py": "",
    "core/__init__.py": "",
    "core/a.py": """
        from . import b                       # a <-> b: a cycle (b imports a lazily)
        def train():
            import mlflow                     # lazy: still a framework import
            from ..tools import cli           # lazy and relative: still an upper layer
            return mlflow, cli
        """,
    "core/b.py": """
        import importlib
        def late():
            from fake.core.a import train
            return train, importlib.import_module("optuna.samplers")
        """,
    "core/sub/__init__.py": "",
    "core/sub/c.py": "from ...framework import hooks  # three dots: the package itself\n",
    "framework/__init__.py": "",
    "framework/hooks.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from fake.tools import cli\n",
    "tools/__init__.py": "",
    "tools/cli.py": "import os\n",
    "stray.py": "",
}
FAKE_LAYERS, FAKE_ENTRY = ["core", "framework", "tools"], {"fake": "core"}


def test_checks_flag_a_fake_package(tmp_path):
    src = _package(tmp_path, FAKE)
    assert forbidden_findings(src, "fake", "core", FRAMEWORKS) == [
        "fake.core.a imports mlflow  (fake/core/a.py:4 (lazy))",
        "fake.core.a imports fake.tools.cli  (fake/core/a.py:5 (lazy))",
        "fake.core.b imports optuna.samplers  (fake/core/b.py:5 (lazy))",
        "fake.core.sub.c imports fake.framework.hooks  (fake/core/sub/c.py:1)",
    ]
    assert cycle_findings(src, "fake") == [
        "cycle of 2 modules: fake.core.a, fake.core.b",
        "    fake.core.a -> fake.core.b  (fake/core/a.py:2)",
        "    fake.core.b -> fake.core.a  (fake/core/b.py:4 (lazy))",
    ]
    assert layer_findings(src, "fake", FAKE_LAYERS, FAKE_ENTRY) == [
        "fake.stray (fake/stray.py) is in no layer",
        "fake.core.a [core] -> fake.tools.cli [tools]  (fake/core/a.py:5 (lazy))",
        "fake.core.sub.c [core] -> fake.framework.hooks [framework]  (fake/core/sub/c.py:1)",
        "fake.framework.hooks [framework] -> fake.tools.cli [tools]  (fake/framework/hooks.py:3 (lazy))",
    ]
    # an allowed edge is out of both checks, and the allow-list check sees an entry that is no import
    allowed = [("fake.core.b", "fake.core.a"), ("fake.framework.hooks", "fake.tools.cli")]
    assert cycle_findings(src, "fake", allowed) == []
    assert "fake.framework.hooks [framework] -> fake.tools.cli [tools]" not in "\n".join(
        layer_findings(src, "fake", FAKE_LAYERS, FAKE_ENTRY, allowed)
    )
    assert allowed_edges_missing(src, "fake", [*allowed, ("fake.tools.cli", "fake.core.b")]) == [
        "fake.tools.cli -> fake.core.b"
    ]


def test_checks_flag_violations_injected_into_a_copy_of_the_package(tmp_path):
    """The real tree, copied, with a lazy MLflow import and a lazy relative import of tools/ added to a core module
    and a cycle through a lazy import added to tools/: each check names the new lines."""
    shutil.copytree(SRC / PACKAGE, tmp_path / PACKAGE, ignore=shutil.ignore_patterns("__pycache__"))
    core = tmp_path / PACKAGE / "core" / "geometry.py"
    n = len(core.read_text().splitlines())
    core.write_text(
        core.read_text() + "\n\ndef _injected():\n    import mlflow\n    from ..tools import bench\n"
        "    return mlflow, bench\n"
    )
    tool = tmp_path / PACKAGE / "tools" / "injected.py"
    tool.write_text("def f():\n    from overproj_pipeline.tools import injected_too\n")
    (tmp_path / PACKAGE / "tools" / "injected_too.py").write_text("from . import injected\n")
    where = f"{PACKAGE}/core/geometry.py"
    core_found = "\n".join(forbidden_findings(tmp_path, PACKAGE, "core", FRAMEWORKS))
    assert f"imports mlflow  ({where}:{n + 4} (lazy))" in core_found
    assert f"imports {PACKAGE}.tools.bench  ({where}:{n + 5} (lazy))" in core_found
    upward = "\n".join(layer_findings(tmp_path, PACKAGE, LAYERS, ENTRY_POINTS, ALLOWED))
    assert f"{PACKAGE}.core.geometry [core] -> {PACKAGE}.tools.bench [tools]  ({where}:{n + 5} (lazy))" in upward
    cycle = "\n".join(cycle_findings(tmp_path, PACKAGE, ALLOWED))
    assert f"{PACKAGE}.tools.injected -> {PACKAGE}.tools.injected_too" in cycle
    assert f"{PACKAGE}.tools.injected_too -> {PACKAGE}.tools.injected" in cycle


def test_relative_imports_resolve_from_the_importing_file(tmp_path):
    src = _package(
        tmp_path,
        {
            "__init__.py": "",
            "p/__init__.py": "from . import q\nfrom .q import name\n",
            "p/q.py": "from .. import p\nfrom ..p.q import x\n",
        },
    )
    modules = modules_of(src, "fake")
    assert [i.target for i in imports_of(src / "fake/p/__init__.py", "fake.p", modules)] == ["fake.p.q", "fake.p.q"]
    assert [i.target for i in imports_of(src / "fake/p/q.py", "fake.p.q", modules)] == ["fake.p", "fake.p.q"]
    (src / "fake/p/q.py").write_text("from .... import nothing\n")
    with pytest.raises(ValueError, match="beyond the top-level package"):
        imports_of(src / "fake/p/q.py", "fake.p.q", modules)


def test_cycles_are_strongly_connected_components():
    assert cycles([("a", "b"), ("b", "c"), ("c", "a"), ("c", "d"), ("d", "e"), ("e", "d"), ("f", "a")]) == [
        ["a", "b", "c"],
        ["d", "e"],
    ]
    assert cycles([("a", "b"), ("b", "c")]) == []
