"""The figures step of ``ablation_coord_transform``: Figures 12-15 as PNG files (and parent-run artifacts), and
figure layouts checked with errors that name their YAML key."""

from __future__ import annotations

import cv2
import mlflow
import pandas as pd
import pytest

from overproj_pipeline.core.config import ConfigError
from tests.helpers.pipelines import run

NAME = "ablation_coord_transform"
TINY = {
    f"{NAME}.epochs": 2,
    f"{NAME}.progress": False,
    f"{NAME}.grid.set": ["Set01"],
    f"{NAME}.grid.arch": ["XS", "S"],
    f"{NAME}.grid.mode": ["both_dev", "no_dev"],
}
FIGURES = ["fig12_ct_overall", "fig13_ct_by_arch", "fig14_ct_by_set", "fig15_ct_by_mode"]


@pytest.mark.slow
def test_the_four_ct_figures_are_written_as_png(simulated):
    parent = run(simulated, NAME, TINY)
    results = pd.read_csv(simulated / f"data/07_model_output/{NAME}/results.csv")
    assert len(results) == 8 and set(results["status"]) == {"ok"}
    folder = simulated / f"data/08_reporting/{NAME}/figures"
    assert sorted(p.name for p in folder.iterdir()) == sorted(f"{f}.png" for f in FIGURES)
    images = {f: cv2.imread(str(folder / f"{f}.png")) for f in FIGURES}
    for figure, image in images.items():
        assert image is not None and image.ndim == 3 and image.shape[0] >= 300 and image.std() > 10, figure
    assert len({image.tobytes() for image in images.values()}) == 4  # each its own plot
    logged = mlflow.MlflowClient().list_artifacts(parent, "figures")
    assert sorted(a.path for a in logged) == sorted(f"figures/{f}.png" for f in FIGURES)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("fig13_ct_by_arch.byy", "arch", r"ablation_coord_transform\.figures\.fig13_ct_by_arch\.byy is not a known"),
        ("fig14_ct_by_set.by", "colour", r"ablation_coord_transform\.figures\.fig14_ct_by_set\.by must be 'set', "),
        (
            "fig12_ct_overall.where",
            {"camera": 1},
            r"ablation_coord_transform\.figures\.fig12_ct_overall\.where names "
            r"unknown axis \['camera'\]",
        ),
        ("fig15_ct_by_mode.metric", "MME", r"ablation_coord_transform\.figures\.fig15_ct_by_mode\.metric must be"),
    ],
)
def test_a_bad_figure_layout_names_its_key(project, key, value, message):
    with pytest.raises(ConfigError, match=message):
        run(project, NAME, {**TINY, f"{NAME}.figures.{key}": value})
