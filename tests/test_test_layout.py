"""The tests' own layout: what test files share lives in tests/helpers/ (or a conftest.py fixture); no file imports a
test file or a conftest.py, not even in the code of a subprocess it starts."""

from __future__ import annotations

import ast
import re
import textwrap
from pathlib import Path

import pytest

from tests.helpers import ROOT
from tests.helpers.imports import imports_of, modules_of

# Modules under tests/ that are neither test files, conftest.py nor helpers, and may be imported: each with its reason.
TOOLS = {
    "tests.regression.ci_profile": "the `ci` profile's command line (python -m tests.regression.ci_profile, in the "
    "README); the regression tests read its baseline and run its profile",
}
# files whose strings are not code to run: this one's are the files of the fake tests/ that the check must flag
TEXT_NOT_CODE = {"tests.test_test_layout"}
# an import statement in the text of a string: code run by ``python -c`` in a subprocess
_IMPORT_IN_TEXT = re.compile(r"^\s*(?:from\s+(\.*[\w.]*)\s+import\s+([\w, ]+)|import\s+([\w., ]+))", re.M)


def _is_test_module(name: str) -> bool:
    last = name.rsplit(".", 1)[-1]
    return last == "conftest" or last.startswith("test_") or last.endswith("_test")


def _imported(path: Path, module: str, modules: dict[str, Path]) -> list[tuple[str, int]]:
    """(module, line) of every import of the file: its statements (lazy ones too) and those in its strings."""
    found = [(imp.target, imp.line) for imp in imports_of(path, module, modules)]
    if module in TEXT_NOT_CODE:
        return found
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            for match in _IMPORT_IN_TEXT.finditer(node.value):
                base, names, plain = match.groups()
                if plain:
                    found += [(n.strip(), node.lineno) for n in plain.split(",") if n.strip()]
                else:
                    found += [(base, node.lineno)] + [
                        (f"{base}.{n.strip()}", node.lineno) for n in names.split(",") if n.strip()
                    ]
    return found


def layout_findings(root: Path, package: str = "tests") -> list[str]:
    """One line per file under ``root/package`` that is in no allowed place, and per import of a test file or a
    conftest (by any file under it, helpers included)."""
    modules = modules_of(root, package)
    lines = []
    for module, path in modules.items():
        where = path.relative_to(root)
        parts = module.split(".")
        if not (
            path.name in ("__init__.py", "conftest.py")
            or _is_test_module(module)
            or parts[:2] == [package, "helpers"]
            or module in TOOLS
        ):
            lines.append(f"{where}: neither a test file, a conftest.py nor in {package}/helpers/: move it there")
        for target, line in _imported(path, module, modules):
            if _is_test_module(target):
                lines.append(
                    f"{where}:{line} imports {target}: move what it shares to {package}/helpers/ "
                    "(or a fixture of a conftest.py)"
                )
    return lines


def test_no_test_file_imports_a_test_file_or_a_conftest():
    found = layout_findings(ROOT)
    if found:
        pytest.fail(f"test layout ({len(found)}):\n" + "\n".join(found), pytrace=False)


def test_the_listed_tools_exist():
    assert set(TOOLS) <= set(modules_of(ROOT, "tests")), "TOOLS lists modules that are gone"


def test_the_check_can_fail(tmp_path):
    files = {
        "__init__.py": "",
        "conftest.py": "ROOT = 1\n",
        "small_set.py": "SET = {}\n",
        "helpers/__init__.py": "from tests.conftest import ROOT\n",
        "sub/__init__.py": "",
        "sub/conftest.py": "from tests.sub.test_b import X\n",
        "sub/test_b.py": "X = 1\n",
        "test_a.py": """
            from tests.helpers import ROOT
            from tests.sub import test_b
            from .sub.conftest import X
            def test_x():
                from . import conftest
            WORKER = '''
            import sys
            from test_b import X
            '''
            """,
    }
    for name, text in files.items():
        (tmp_path / "tests" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "tests" / name).write_text(textwrap.dedent(text))
    assert layout_findings(tmp_path) == [
        "tests/helpers/__init__.py:1 imports tests.conftest: move what it shares to tests/helpers/ "
        "(or a fixture of a conftest.py)",
        "tests/small_set.py: neither a test file, a conftest.py nor in tests/helpers/: move it there",
        "tests/sub/conftest.py:1 imports tests.sub.test_b: move what it shares to tests/helpers/ "
        "(or a fixture of a conftest.py)",
        "tests/test_a.py:3 imports tests.sub.test_b: move what it shares to tests/helpers/ "
        "(or a fixture of a conftest.py)",
        "tests/test_a.py:4 imports tests.sub.conftest: move what it shares to tests/helpers/ "
        "(or a fixture of a conftest.py)",
        "tests/test_a.py:6 imports tests.conftest: move what it shares to tests/helpers/ "
        "(or a fixture of a conftest.py)",
        "tests/test_a.py:7 imports test_b: move what it shares to tests/helpers/ (or a fixture of a conftest.py)",
    ]
