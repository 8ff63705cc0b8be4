"""The report is the ordered list ``report.sections``: the worked example of docs/pipelines.md ("The report's
sections"), one module added to the sections, lands where the list puts it; an unknown section is named."""

from __future__ import annotations

import json
import re
import sys

import pytest
import yaml

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting import paper_report, sections
from tests.helpers import ROOT

DOC = ROOT / "docs/pipelines.md"
PAPER = json.loads((ROOT / "data/01_raw/paper_tables.json").read_text())


@pytest.fixture
def added(tmp_path, monkeypatch):
    """docs' ``set_sizes`` section, as a module of the sections (a folder added to the package's path)."""
    section = DOC.read_text().split("### The report's sections", 1)[1]
    (tmp_path / "set_sizes.py").write_text(re.search(r"```python\n(.*?)```", section, re.S).group(1))
    monkeypatch.setattr(sections, "__path__", [*sections.__path__, str(tmp_path)])
    monkeypatch.delitem(sys.modules, f"{sections.__name__}.set_sizes", raising=False)
    yield "set_sizes"
    sys.modules.pop(f"{sections.__name__}.set_sizes", None)


def _parameters(order: list[str]) -> dict:
    return {"report": {"experiments": [], "sections": order}, "simulate": {"sets": {}}, "hyperparameters": {}}


def test_the_default_order_names_modules_of_the_sections():
    report = yaml.safe_load((ROOT / "conf/base/parameters_report.yml").read_text())["report"]
    assert report["sections"][:3] == ["header", "sets_and_presets", "first_experiment"]
    assert set(report["sections"]) == set(sections.names())


def test_an_added_section_is_placed_where_the_list_says(added):
    out = paper_report.build_report(_parameters(["header", added, "conclusions"]), PAPER, "0", "ci")
    md = out["markdown"]
    header, sizes, concl = (md.index(t) for t in ("# OverProjNet", "# Runs per experiment", "# Conclusions"))
    assert header < sizes < concl and "kedro run --pipelines=report --env ci" in md
    assert list(out["tables"]) == ["conclusions"]
    swapped = paper_report.build_report(_parameters(["conclusions", added]), PAPER, "0", "ci")["markdown"]
    assert swapped.index("# Conclusions") < swapped.index("# Runs per experiment") and "# OverProjNet" not in swapped


def test_a_switched_off_section_adds_nothing():
    params = _parameters(["conclusions", "qualitative"])
    params["report"]["qualitative"] = False
    only = paper_report.build_report(params, PAPER, "0")["markdown"]
    assert only == paper_report.build_report(_parameters(["conclusions"]), PAPER, "0")["markdown"]


def test_an_unknown_section_or_no_list_is_named():
    with pytest.raises(ConfigError, match=r"report.sections names 'nope', which is no section; sections: beyond, "):
        paper_report.build_report(_parameters(["header", "nope"]), PAPER, "0")
    with pytest.raises(ConfigError, match=r"report.sections must be a list of sections \(beyond, .*got None"):
        paper_report.build_report(_parameters(None), PAPER, "0")
