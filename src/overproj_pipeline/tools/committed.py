"""The committed result files under ``results/``: where they live and how they are read.

Shared by the export (:mod:`overproj_pipeline.tools.fidelity_results`, which writes them) and the generated
sections of docs/results.md (:mod:`overproj_pipeline.tools.readme_sections`, which renders them), so that neither
imports the other for them.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

PAPER_FIDELITY = Path("results/paper_fidelity")  # one <experiment>.csv per experiment of the paper, provenance.json
BEYOND = Path("results/beyond")  # the tables and the limit plot of the newest `beyond` run
REGRESSION = Path("results/regression")  # power.csv of the regression check (tools/power.py)
SWEEP = Path("results/sweep")  # the newest `sweep` and `sweep_vs_paper` runs (tools/sweep_results.py)
ZONES = Path("results/zones")  # the danger zones of the zones_grid runs (tools/zones_results.py): coverage.csv
ZONES_PAPER_EPOCHS = ZONES / "paper_epochs"  # the same at the paper's 5000 epochs (XS-L, and XL where trained)
SEED_CELLS = (
    PAPER_FIDELITY / "seeds"
)  # seed_cells.csv: the cells outside ±.03 with their seeds (tools/fidelity_seeds.py)
FIGURES = PAPER_FIDELITY / "figures"  # Figures 12-15 drawn from the committed ablation_coord_transform.csv


def load(folder: Path) -> dict[str, pd.DataFrame]:
    """``{name: table}`` of every ``<name>.csv`` in ``folder`` (``{}`` if there is none)."""
    return {p.stem: pd.read_csv(p) for p in sorted(Path(folder).glob("*.csv"))}


def parameters(root: Path) -> dict:
    """The project's base parameters under ``root/conf`` (the grids and layouts the committed files follow)."""
    from overproj_pipeline.framework.config_loader import ProjectConfigLoader
    from overproj_pipeline.settings import CONFIG_LOADER_ARGS

    return ProjectConfigLoader(str(Path(root) / "conf"), **CONFIG_LOADER_ARGS)["parameters"]
