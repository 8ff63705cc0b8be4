"""qualitative: frames drawn where the data says, the random and largest-error frames, and the errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core.config import ConfigError, validate
from overproj_pipeline.reporting import qualitative as q
from overproj_pipeline.reporting.render import BOX, FLOOR, TARGET

W, H = 1280, 720


def _frame(predictions=(("XS", (900.0, 200.0), 4.5), ("M", (300.0, 600.0), 12.0))):
    return q.draw_frame(W, H, (100.0, 150.0, 400.0, 450.0), (700.0, 500.0), list(predictions), "Set01  sample 7")


def test_box_star_and_circles_land_on_their_pixels():
    image = _frame()
    assert image.shape[1] == W and image.shape[0] > H  # the caption band below the image
    assert tuple(image[300, 100]) == BOX and tuple(image[150, 250]) == BOX  # left and top edges
    assert tuple(image[300, 400]) == BOX and tuple(image[450, 250]) == BOX  # right and bottom edges
    assert tuple(image[300, 405]) == FLOOR and tuple(image[455, 250]) == FLOOR
    assert tuple(image[300, 250]) == FLOOR  # inside the box, nothing drawn
    assert tuple(image[500, 700]) == TARGET
    assert tuple(image[200, 900]) == q.ARCH_COLOURS["XS"] and tuple(image[600, 300]) == q.ARCH_COLOURS["M"]
    assert tuple(image[50, 1200]) == FLOOR and tuple(image[H - 1, 0]) == FLOOR


def test_caption_holds_a_legend_entry_per_architecture():
    def caption_colours(image):
        band = image[H:].reshape(-1, 3)
        return {tuple(c) for c in band}

    two = caption_colours(_frame())
    assert {q.ARCH_COLOURS["XS"], q.ARCH_COLOURS["M"], TARGET} <= two
    one = caption_colours(_frame([("XS", (900.0, 200.0), 4.5)]))
    assert q.ARCH_COLOURS["M"] not in one


def test_legend_wraps_into_more_rows_when_it_is_wider_than_the_frame():
    def band_height(archs):
        return q.draw_frame(640, 360, (10, 10, 50, 50), (30, 60), [(a, (0, 0), 123.4) for a in archs], "t").shape[0]

    assert band_height(["XS"]) < band_height(["XS", "S", "M", "L", "XL"])


def test_a_prediction_without_a_pixel_is_left_out_of_the_image():
    image = _frame([("XS", (np.nan, np.nan), np.nan)])
    assert not (image[:H] == q.ARCH_COLOURS["XS"]).all(-1).any()


def test_a_prediction_off_the_image_is_a_ring_on_its_border():
    image = _frame([("XS", (5000.0, 300.0), 4000.0)])
    rows, cols = np.nonzero((image[:H] == q.ARCH_COLOURS["XS"]).all(-1))
    assert len(cols) and cols.min() > W - 30 and abs(rows.mean() - 300) < 2
    assert tuple(image[300, W - 1]) != q.ARCH_COLOURS["XS"]  # hollow: the border pixel is the ring's centre


def test_compose_puts_frames_side_by_side_at_the_figure_width():
    frames = [_frame(), _frame(), _frame()]
    figure = q.compose(frames)
    assert figure.shape[1] == q.FIGURE_WIDTH
    assert figure.shape[0] == pytest.approx(frames[0].shape[0] * q.FIGURE_WIDTH / (3 * W), abs=3)
    small = q.compose([np.zeros((10, 20, 3), np.uint8), np.zeros((14, 20, 3), np.uint8)])
    assert small.shape == (14, 44, 3)  # padded to one height, a 4-px gap, not upscaled
    with pytest.raises(ValueError, match="no frames"):
        q.compose([])


def _runs(sets=("Set01", "Set02"), archs=("XS", "M"), **axes):
    rows = []
    for s in sets:
        for i, a in enumerate(archs):
            spec = {
                "set": s,
                "mode": "both_dev",
                "arch": a,
                "transform": True,
                "loss": "mse",
                "batch_norm": False,
                "dropout": 0.0,
                "seed": 0,
                **axes,
            }
            rows.append(
                {
                    "run_name": f"{a}-{s}-s{spec['seed']}",
                    **spec,
                    "status": "ok",
                    "reason": None,
                    "test_acc": 0.5 + 0.1 * i,
                    "test_ME": 10.0 - i,
                }
            )
    return pd.DataFrame(rows)


def _predictions(runs, n=40, seed=1):
    """The test predictions of ``runs``: the same boxes and projections in every run of a set."""
    rng, parts = np.random.default_rng(seed), []
    x, y = rng.uniform(100, 1100, n), rng.uniform(100, 600, n)
    for name in runs["run_name"]:
        err, angle = rng.uniform(0, 50, n), rng.uniform(0, 2 * np.pi, n)
        parts.append(
            pd.DataFrame(
                {
                    "run_name": name,
                    "sample": np.arange(1000, 1000 + n),
                    "x_l": x - 50,
                    "y_t": y - 80,
                    "x_r": x + 50,
                    "y_b": y,
                    "proj_x": x,
                    "proj_y": y + 20,
                    "pred_x": x + err * np.cos(angle),
                    "pred_y": y + 20 + err * np.sin(angle),
                    "error_px": err,
                }
            )
        )
    return pd.concat(parts, ignore_index=True)


def test_worst_samples_are_the_largest_errors_of_the_best_run():
    runs = _runs()
    preds = _predictions(runs)
    worst = q.worst_samples(q.attach_runs(preds, runs), 3)
    assert set(worst) == {"Set01", "Set02"}
    for set_name, (run_name, samples) in worst.items():
        assert run_name == f"M-{set_name}-s0"  # higher test_acc than XS
        own = preds[preds["run_name"] == run_name].set_index("sample")["error_px"]
        assert samples == list(own.sort_values(ascending=False).index[:3])
        assert own[samples].min() >= own.drop(samples).max()


def test_best_run_ties_go_to_the_lower_mean_error():
    runs = _runs(sets=("Set01",))
    runs["test_acc"] = 0.7
    assert q.best_runs(q.attach_runs(_predictions(runs), runs)) == {"Set01": "M-Set01-s0"}  # test_ME 9 < 10


def test_random_samples_follow_the_seed_and_are_common_to_all_architectures():
    runs = _runs()
    preds = q.attach_runs(_predictions(runs), runs)
    preds = preds[~((preds["arch"] == "XS") & (preds["sample"] < 1010))]  # XS lacks the first ten samples
    first = q.random_samples(preds, 5, seed=0)
    assert first == q.random_samples(preds, 5, seed=0)
    assert first != q.random_samples(preds, 5, seed=1)
    assert first["Set01"] != first["Set02"]  # sets of the same sample ids draw differently
    assert all(len(s) == 5 == len(set(s)) and min(s) >= 1010 for s in first.values())
    assert q.random_samples(preds, 100, seed=0)["Set01"] == list(range(1010, 1040))


def test_random_samples_of_one_set_do_not_depend_on_the_others():
    runs = _runs()
    preds = q.attach_runs(_predictions(runs), runs)
    alone = q.random_samples(preds[preds["set"] == "Set02"], 4, seed=3)
    assert alone["Set02"] == q.random_samples(preds, 4, seed=3)["Set02"]


def test_figures_one_per_set_and_kind():
    runs = _runs()
    config = q.Qualitative(random_frames=2, worst_frames=1)
    preds = q.select_predictions(_predictions(runs), runs, config.where.model_dump(exclude_none=True))
    figures = q.figures(preds, config, {"Set01": (W, H), "Set02": (W, H)})
    assert sorted(figures) == ["fig18_Set01", "fig18_Set02", "fig21_Set01", "fig21_Set02"]
    assert figures["fig18_Set01"].shape[1] == q.FIGURE_WIDTH  # two 1280-px frames, downscaled
    assert figures["fig21_Set01"].shape[1] == W  # one frame, kept at its size


def test_where_selects_the_runs():
    runs = pd.concat([_runs(), _runs(seed=1)], ignore_index=True)
    chosen = q.select_runs(runs, {"seed": [1], "arch": "M"})
    assert sorted(chosen["run_name"]) == ["M-Set01-s1", "M-Set02-s1"]


def test_selection_errors_name_the_key():
    runs = pd.concat([_runs(), _runs(seed=1)], ignore_index=True)
    with pytest.raises(ValueError, match=r"qualitative.where .*selects none.*kedro run --pipelines=train"):
        q.select_runs(runs, {"set": ["Set09"]})
    with pytest.raises(ValueError, match=r"qualitative.where.colour: train.results has no column"):
        q.select_runs(runs, {"colour": ["red"]})
    with pytest.raises(ValueError, match=r"several runs of one set .*pin seed in qualitative.where"):
        q.select_runs(runs, {"arch": ["M"]})


def test_failed_runs_are_left_out_unless_all_failed():
    runs = _runs()
    runs.loc[runs["arch"] == "XS", "status"] = "failed"
    assert set(q.select_runs(runs, {})["arch"]) == {"M"}
    runs["status"] = "failed"
    with pytest.raises(ValueError, match="every run qualitative.where selects failed"):
        q.select_runs(runs, {})


def test_attached_predictions_go_by_set_then_architecture():
    runs = _runs(archs=("XL", "S", "XS"))[::-1]
    attached = q.attach_runs(_predictions(runs), runs).drop_duplicates("run_name")
    assert list(attached["run_name"]) == [
        "XS-Set01-s0",
        "S-Set01-s0",
        "XL-Set01-s0",
        "XS-Set02-s0",
        "S-Set02-s0",
        "XL-Set02-s0",
    ]
    assert attached["test_acc"].notna().all()


def test_a_run_without_predictions_is_named():
    runs = _runs()
    preds = _predictions(runs)
    with pytest.raises(ValueError, match=r"M-Set02-s0 of the results have no predictions.*--pipelines=train"):
        q.attach_runs(preds[preds["run_name"] != "M-Set02-s0"], runs)


def test_image_size_errors_name_the_set():
    runs = _runs()
    preds = q.attach_runs(_predictions(runs), runs)
    with pytest.raises(ValueError, match=r"set Set02 is not in simulate.sets: .*qualitative.image_sizes.Set02"):
        q.figures(preds, q.Qualitative(), {"Set01": (W, H)})
    for size in ((640, H), (W, 360)):  # too narrow, too low
        with pytest.raises(ValueError, match=rf"set Set01: its boxes reach .* outside its image size {size[0]}x"):
            q.figures(preds, q.Qualitative(), {"Set01": size, "Set02": (W, H)})


@pytest.mark.parametrize(
    "params, key",
    [
        ({"random_frames": 0}, "qualitative.random_frames"),
        ({"worst_frames": 9}, "qualitative.worst_frames"),
        ({"seed": -1}, "qualitative.seed"),
        ({"where": {"sett": "Set01"}}, "qualitative.where.sett"),
        ({"where": {"mode": "sideways"}}, "qualitative.where.mode"),
        ({"image_sizes": {"CRI_Set01": [1920]}}, "qualitative.image_sizes.CRI_Set01"),
        ({"frames": 3}, "qualitative.frames"),
    ],
)
def test_bad_parameters_name_their_key(params, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        validate(q.Qualitative, params, "qualitative")


def test_defaults_pin_every_axis_but_set_and_arch():
    where = validate(q.Qualitative, {}, "qualitative").where.model_dump(exclude_none=True)
    assert where == {
        "mode": ["both_dev"],
        "transform": [True],
        "loss": ["mse"],
        "batch_norm": [False],
        "dropout": [0.0],
        "seed": [0],
    }
