"""Geometry-augmented training pairs from a camera fitted to the labels (the recipe's data)."""

import copy

import numpy as np
import pytest

from overproj_pipeline.core import inputs
from overproj_pipeline.core.config import ConfigError, validate
from overproj_pipeline.core.experiment import Augment, validate_experiment
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.fitting import synthetic
from overproj_pipeline.fitting.baselines import oracle_predictions
from overproj_pipeline.fitting.synthetic import box_sigma, synthetic_pairs
from tests.helpers.small_set import SMALL_SET

SET = copy.deepcopy(SMALL_SET)
SET["split"] = {"train": 0.05, "val": 0.05, "test": 0.2}  # about 75 labels: a camera fit takes seconds
W, H = SET["camera"]["width"], SET["camera"]["height"]


@pytest.fixture(scope="module")
def frames():
    return simulate_set(SET, seed=0, modes=("no_dev", "both_dev"))


def _train(table):
    return table[table["split"] == "train"]


@pytest.mark.slow
def test_noise_free_synthetic_pairs_obey_the_true_geometry(frames):
    rows, summary = synthetic_pairs(_train(frames["no_dev"]), W, H, Augment(samples=300, seed=1))
    assert len(rows) == 300 and summary["box_sigma_px"] < 0.05
    assert (rows["x_l"] >= 0).all() and (rows["x_r"] < W).all() and (rows["x_r"] > rows["x_l"]).all()
    # the true camera and object map each synthetic box (noise below 0.05 px) back to its synthetic projection
    pred = oracle_predictions(rows, SET["camera"], SET["object"], (-10.0, 10.0))
    err = np.hypot(*(pred - rows[["proj_x", "proj_y"]].to_numpy()).T)
    assert np.median(err) < 0.5 and np.mean(err < 2.0) > 0.95


@pytest.mark.slow
def test_box_noise_is_estimated_from_the_residuals(frames):
    rows, summary = synthetic_pairs(_train(frames["both_dev"]), W, H, Augment(samples=200, seed=0))
    assert 0.6 < summary["box_sigma_px"] < 1.4  # the simulated sigma is 1.0 px
    assert box_sigma(1.0) == pytest.approx(np.sqrt(3.0))
    again, _ = synthetic_pairs(_train(frames["both_dev"]), W, H, Augment(samples=200, seed=0))
    assert rows.equals(again)  # the same fit (cached) and the same seed: the same draws
    other, _ = synthetic_pairs(_train(frames["both_dev"]), W, H, Augment(samples=200, seed=0, jitter=2.0))
    assert not rows.equals(other)


@pytest.mark.slow
def test_augmented_inputs_add_rows_and_change_the_run_key(frames):
    table = frames["both_dev"]
    data = {"table": table, "camera": None, "digest": "d0", "source": "mem"}
    plain = inputs.model_input(data, True, "train", "Set01/both_dev")
    aug = synthetic.augmented(data, Augment(samples=150), "Set01/both_dev")
    assert (aug["table"]["split"].iloc[len(table) :] == "train").all()
    more = inputs.model_input(aug, True, "train", "Set01/both_dev")
    assert len(more["X_train"]) == len(plain["X_train"]) + 150
    np.testing.assert_array_equal(more["X_test"], plain["X_test"])  # val and test stay the labelled poses
    assert (
        inputs.meta(more)["digest"] != "d0"
        and aug["digest"] != synthetic.augmented(data, Augment(samples=151), "Set01/both_dev")["digest"]
    )


def test_augment_settings_are_checked():
    with pytest.raises(ConfigError, match=r"augment\.samples"):
        validate(Augment, {"samples": 0}, "augment")
    with pytest.raises(ConfigError, match=r"e\.augment\.sampels"):
        validate_experiment("e", {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"]}, "augment": {"sampels": 10}})
    with pytest.raises(ValueError, match="augment.method"):
        synthetic_pairs(None, W, H, Augment(method="flip"))
