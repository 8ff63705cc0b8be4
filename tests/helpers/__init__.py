"""Helpers shared by the test files: import them from here (``from tests.helpers.pipelines import run``).

A test file never imports another test file (``test_*.py``) or a ``conftest.py``: what two test files share lives
in this package, or in a fixture of a ``conftest.py`` (tests/test_test_layout.py checks it).
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the project's root folder
