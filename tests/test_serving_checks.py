"""The served pyfunc model: integer or float pixels in, and the annotation format's box rules on its input; a real
``mlflow models serve`` answers a bad request with HTTP 400, the reason in its message and no server paths."""

from __future__ import annotations

import ast
import json
import os
import shutil
import sys
import tempfile
import urllib.error
import urllib.request
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.exceptions import MlflowException

from overproj_pipeline import serving
from overproj_pipeline.core.models import OverProjNet
from overproj_pipeline.core.preprocess import BOX
from tests.helpers import ROOT
from tests.helpers.servers import free_port, server

# one worker runs this module, so that its module fixtures are built once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("serving_model")

SETTINGS = {"hidden": [8], "batch_norm": False, "dropout": 0.0, "width": 1280, "height": 720, "transform": True}
BOXES = pd.DataFrame([[100, 50, 200, 150], [600, 300, 700, 500], [10, 10, 20, 700]], columns=BOX)


# A zone calibration as core.zones.served_calibration gives it: two box-height bins, two levels.
ZONES = {"levels": [0.9, 0.95], "edges": [150.0], "n": [150, 148], "radii": [[4.0, 6.0], [9.0, 12.5]]}


@pytest.fixture(scope="module")
def logged(tmp_path_factory, empty_mlflow_store) -> dict:
    """A tiny model logged to a sqlite store, and the same with zones registered as ``overproj-Tiny@champion``:
    ``{"folder", "uri", "run_id", "champion"}``."""
    tmp = tmp_path_factory.mktemp("serving")
    shutil.copy(empty_mlflow_store, tmp / "mlflow.db")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    mlflow.set_tracking_uri(uri)
    mlflow.set_experiment("serving")
    net = OverProjNet(SETTINGS["hidden"])
    with mlflow.start_run() as run:
        serving.log_model(net, SETTINGS, BOXES.astype("float64"))
    champion = serving.register_champion(run.info.run_id, net, SETTINGS, BOXES.astype("float64"), ZONES, "Tiny")
    return {"folder": tmp, "uri": uri, "run_id": run.info.run_id, "champion": champion}


def test_a_logged_model_carries_the_code_it_imports_and_no_more(logged):
    """The model's code folder holds the package files of serving.SERVED_CODE, byte for byte, and the pipelines,
    tools and reporting not; a loaded model imports nothing of the package outside them."""
    import subprocess

    mlflow.set_tracking_uri(logged["uri"])  # other tests of this module point MLflow at stores of their own
    folder = Path(
        mlflow.artifacts.download_artifacts(
            run_id=logged["run_id"],
            artifact_path="model/code",
            tracking_uri=logged["uri"],
            dst_path=str(logged["folder"] / "dl"),
        )
    )
    package = Path(serving.__file__).parent
    carried = {p.relative_to(folder / "overproj_pipeline").as_posix() for p in folder.rglob("*.py")}
    want = {
        p.relative_to(package).as_posix()
        for part in serving.SERVED_CODE
        for p in ((package / part).rglob("*.py") if (package / part).is_dir() else [package / part])
    }
    assert carried == want and "pipelines/__init__.py" not in carried
    assert all((folder / "overproj_pipeline" / f).read_bytes() == (package / f).read_bytes() for f in carried)
    code = (
        "import sys, mlflow, pandas as pd; m = mlflow.pyfunc.load_model(sys.argv[1]); "
        "m.predict(pd.DataFrame([[600.0, 300.0, 660.0, 380.0]], columns=['x_l', 'y_t', 'x_r', 'y_b'])); "
        "print(sorted(k for k in sys.modules if k.startswith('overproj_pipeline')))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, f"runs:/{logged['run_id']}/model"],
        env={**os.environ, "MLFLOW_TRACKING_URI": logged["uri"]},
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    imported = {
        m.removeprefix("overproj_pipeline").lstrip(".").replace(".", "/")
        for m in ast.literal_eval(done.stdout.strip().splitlines()[-1])
    }
    outside = [m for m in imported if m and not any(f.startswith(m) for f in carried)]
    assert outside == [], outside


def _framework_file() -> str:
    import overproj_pipeline.framework

    return overproj_pipeline.framework.__file__


def test_a_model_loaded_here_leaves_sys_path_to_the_installed_package(logged, monkeypatch):
    """MLflow puts a loaded model's code folder (a partial copy of the package) first on sys.path; a worker
    process started afterwards (Dask's, multiprocessing's spawn) inherits that path. The loaded model takes its
    folder off again where the package came from elsewhere, so such a worker imports the whole installed package."""
    import multiprocessing

    mlflow.set_tracking_uri(logged["uri"])
    monkeypatch.setattr(sys, "path", list(sys.path))
    before = list(sys.path)
    mlflow.pyfunc.load_model(f"runs:/{logged['run_id']}/model")
    assert sys.path == before
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        child = pool.apply(_framework_file)
    assert Path(child).parent.parent == Path(serving.__file__).parent


@pytest.mark.slow
def test_the_champion_returns_each_projection_and_its_zone(logged, model):
    """The registered model answers the plain model's projections plus one zone radius per level, by box height."""
    mlflow.set_tracking_uri(logged["uri"])
    assert logged["champion"] == {
        "name": "overproj-Tiny",
        "version": 1,
        "run_id": logged["run_id"],
        "uri": "models:/overproj-Tiny@champion",
    }
    champion = mlflow.pyfunc.load_model("models:/overproj-Tiny@champion")
    out = champion.predict(BOXES)
    assert list(out.columns) == ["proj_x", "proj_y", "zone_90_px", "zone_95_px"]
    np.testing.assert_array_equal(out[["proj_x", "proj_y"]].to_numpy(), model.predict(BOXES).to_numpy())
    # box heights 100, 200, 690 px: the first in the bin below 150 px, the others above it
    np.testing.assert_array_equal(out[["zone_90_px", "zone_95_px"]].to_numpy(), [[4, 6], [9, 12.5], [9, 12.5]])
    outputs = champion.metadata.get_output_schema().input_names()
    assert outputs == ["proj_x", "proj_y", "zone_90_px", "zone_95_px"]


@pytest.fixture(scope="module")
def model(logged):
    """The tiny model loaded back as an MLflow pyfunc."""
    mlflow.set_tracking_uri(logged["uri"])
    return mlflow.pyfunc.load_model(f"runs:/{logged['run_id']}/model")


@pytest.mark.slow
def test_integer_and_float_pixels_give_the_same_projection(model):
    ints = model.predict(BOXES.astype("int64"))
    floats = model.predict(BOXES.astype("float64"))
    assert list(ints.columns) == ["proj_x", "proj_y"] and len(ints) == 3
    assert np.isfinite(ints.to_numpy()).all()
    np.testing.assert_array_equal(ints.to_numpy(), floats.to_numpy())
    mixed = BOXES.astype({"x_l": "int32", "y_t": "float32", "x_r": "int64", "y_b": "float64"})
    np.testing.assert_allclose(model.predict(mixed).to_numpy(), floats.to_numpy(), rtol=1e-6)


@pytest.mark.parametrize(
    "row, message",
    [
        ([200, 50, 100, 150], "row 7: box must have x_r > x_l and y_b > y_t, got (200.0, 50.0, 100.0, 150.0)"),
        ([100, 150, 200, 150], "row 7: box must have x_r > x_l and y_b > y_t"),
        ([100, 50, 5000, 150], "row 7: box (100.0, 50.0, 5000.0, 150.0) lies outside the 1280x720 image"),
        ([-40, 50, 100, 150], "row 7: box (-40.0, 50.0, 100.0, 150.0) lies outside the 1280x720 image"),
    ],
)
@pytest.mark.slow
def test_impossible_boxes_are_rejected_naming_row_and_rule(model, row, message):
    table = pd.concat([BOXES, pd.DataFrame([row], columns=BOX, index=[7])])
    with pytest.raises(Exception) as info:
        model.predict(table.astype("int64"))
    assert message in str(info.value)
    assert "1 invalid box" in str(info.value)


def test_non_numeric_and_missing_values_are_rejected():
    with pytest.raises(ValueError, match="column y_t must hold int or float pixels, got dtype"):
        serving.boxes_from_input(BOXES.astype({"y_t": "str"}), 1280, 720)
    with pytest.raises(ValueError, match="column x_l must hold int or float pixels, got dtype bool"):
        serving.boxes_from_input(BOXES.assign(x_l=True), 1280, 720)
    with pytest.raises(ValueError, match=r"row\(s\) \[1\] have NaN"):
        serving.boxes_from_input(BOXES.astype("float64").assign(y_b=[150.0, np.nan, 700.0]), 1280, 720)
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['y_b'\]"):
        serving.boxes_from_input(BOXES.drop(columns="y_b"), 1280, 720)


def test_many_bad_rows_are_counted():
    bad = pd.DataFrame([[10, 10, 5, 20]] * 8, columns=BOX)
    with pytest.raises(ValueError) as info:
        serving.boxes_from_input(bad, 1280, 720)
    assert "8 invalid box(es)" in str(info.value) and "(and 3 more)" in str(info.value)
    assert "row 0:" in str(info.value) and "row 5:" not in str(info.value)


def test_an_empty_input_says_no_boxes_given(model):
    with pytest.raises(MlflowException) as info:
        model.predict(pd.DataFrame({c: pd.Series([], dtype=object) for c in BOX}))  # as a request of no rows
    assert info.value.error_code == "INVALID_PARAMETER_VALUE" and "no boxes given" in info.value.message
    assert "dtype" not in info.value.message


def test_input_errors_are_mlflow_invalid_parameter_values():
    """The scoring server answers an MlflowException with its own message (HTTP 400), any other exception with a
    generic one and the traceback."""
    for bad in (BOXES.iloc[:0], BOXES.assign(x_l="a"), BOXES.assign(x_r=0), BOXES.drop(columns="x_l")):
        with pytest.raises(serving.ModelInputError) as info:
            serving.boxes_from_input(bad, 1280, 720)
        assert isinstance(info.value, MlflowException) and isinstance(info.value, ValueError)
        assert info.value.get_http_status_code() == 400 and "stack_trace" not in info.value.serialize_as_json()


@pytest.mark.slow
@pytest.mark.process
def test_a_model_logged_the_previous_way_still_loads(tmp_path, empty_mlflow_store):
    """Models logged before (their code folder: tracking/ only) load with this code, and answer the same."""
    shutil.copy(empty_mlflow_store, tmp_path / "mlflow.db")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_experiment("old")
    tracking = Path(serving.__file__).parent / "tracking"
    weights, meta = tmp_path / "weights.pt", tmp_path / "settings.json"
    torch.save(OverProjNet(SETTINGS["hidden"]).state_dict(), weights)
    meta.write_text(json.dumps(SETTINGS))
    with mlflow.start_run() as run:
        mlflow.pyfunc.log_model(
            name="model",
            python_model=str(tracking / "pyfunc_model.py"),
            artifacts={"weights": str(weights), "settings": str(meta)},
            signature=serving.SIGNATURE,
            code_paths=[str(tracking)],
        )
    old = mlflow.pyfunc.load_model(f"runs:/{run.info.run_id}/model")
    assert np.isfinite(old.predict(BOXES.astype("int64")).to_numpy()).all()
    with pytest.raises(MlflowException, match="no boxes given"):
        old.predict(BOXES.iloc[:0])


OLD_PYFUNC = """from mlflow.models import set_model

from overproj_pipeline.serving import OverProjPyfunc

set_model(OverProjPyfunc())
"""


@pytest.mark.slow
def test_a_model_logged_before_the_layers_loads_in_a_process_that_imported_the_package(tmp_path, empty_mlflow_store):
    """A model logged before the package had layers runs a pyfunc_model.py that imports
    ``overproj_pipeline.serving``; loaded where the package is already imported (as here), that path must work."""
    shutil.copy(empty_mlflow_store, tmp_path / "mlflow.db")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.set_experiment("before_layers")
    code = tmp_path / "pyfunc_model.py"
    code.write_text(OLD_PYFUNC)
    weights, meta = tmp_path / "weights.pt", tmp_path / "settings.json"
    torch.save(OverProjNet(SETTINGS["hidden"]).state_dict(), weights)
    meta.write_text(json.dumps(SETTINGS))
    with mlflow.start_run() as run:
        mlflow.pyfunc.log_model(
            name="model",
            python_model=str(code),
            signature=serving.SIGNATURE,
            artifacts={"weights": str(weights), "settings": str(meta)},
        )
    old = mlflow.pyfunc.load_model(f"runs:/{run.info.run_id}/model")
    assert np.isfinite(old.predict(BOXES.astype("float64")).to_numpy()).all()


def _post(url: str, body: str) -> tuple[int, str]:
    request = urllib.request.Request(url, data=body.encode(), headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, response.read().decode()
    except urllib.error.HTTPError as err:
        return err.code, err.read().decode()


@pytest.mark.slow
@pytest.mark.process
def test_the_served_champion_answers_zones_and_bad_requests_with_the_reason_and_no_server_paths(logged):
    """``mlflow models serve -m models:/overproj-Tiny@champion`` on 127.0.0.1: a good request gets each box's
    projection and zones; an empty request and malformed ones get HTTP 400 with the reason in the top-level message,
    no ``stack_trace`` and no path of the server."""
    port = free_port()
    url = f"http://127.0.0.1:{port}/invocations"
    split = lambda rows: json.dumps({"dataframe_split": {"columns": BOX, "data": rows}})  # noqa: E731
    with server(
        [
            "mlflow",
            "models",
            "serve",
            "-m",
            logged["champion"]["uri"],
            "--env-manager",
            "local",
            "-h",
            "127.0.0.1",
            "-p",
            str(port),
        ],
        logged["folder"],
        f"http://127.0.0.1:{port}/ping",
        logged["folder"] / "serve.log",
        MLFLOW_TRACKING_URI=logged["uri"],
    ):
        good = _post(url, split([[100, 50, 200, 150], [600.5, 300, 700, 500]]))
        answers = {
            reason: _post(url, body)
            for reason, body in [
                ("no boxes given", split([])),
                ("row 0: box must have x_r > x_l and y_b > y_t", split([[200, 50, 100, 150]])),
                (
                    "row 1: box (600.0, 300.0, 700.0, 900.0) lies outside the 1280x720 image",
                    split([[100, 50, 200, 150], [600, 300, 700, 900]]),
                ),
                ("column x_l must hold int or float pixels", split([["a", 50, 100, 150]])),
            ]
        }
    assert good[0] == 200 and len(json.loads(good[1])["predictions"]) == 2
    assert [p["zone_95_px"] for p in json.loads(good[1])["predictions"]] == [6.0, 12.5]
    server_paths = [str(ROOT), sys.prefix, str(logged["folder"]), tempfile.gettempdir() + "/"]
    for reason, (status, body) in answers.items():
        answer = json.loads(body)
        assert status == 400 and answer["error_code"] == "INVALID_PARAMETER_VALUE", (reason, body)
        assert reason in answer["message"], (reason, body)
        assert "stack_trace" not in answer and "Traceback" not in body, body
        assert not [p for p in server_paths if p in body], body


def test_a_failure_of_the_model_itself_names_no_server_path(monkeypatch, caplog):
    """Not the input's fault: INTERNAL_ERROR naming the exception type only; the traceback goes to the server log."""
    pyfunc = serving.OverProjPyfunc()
    pyfunc.settings, pyfunc.model = SETTINGS, OverProjNet(SETTINGS["hidden"])

    def broken(*args):
        raise RuntimeError("cannot open /srv/secret/weights.pt")

    monkeypatch.setattr(serving, "predict_pixels", broken)
    with caplog.at_level("ERROR", logger="overproj_pipeline.serving"), pytest.raises(MlflowException) as info:
        pyfunc.predict(None, BOXES)
    assert info.value.error_code == "INTERNAL_ERROR" and "RuntimeError" in info.value.message
    assert "/srv/secret" not in info.value.serialize_as_json() and "/srv/secret" in caplog.text
