"""Simulation parameters: invertible distortion and strict numeric types, errors naming the key path."""

from __future__ import annotations

import copy
import os
import re
import sys
from pathlib import Path

import click
import numpy as np
import pandas as pd
import pytest
import yaml

from overproj_pipeline.core.config import ConfigError, Simulate, distortion_problem, validate
from overproj_pipeline.core.experiment import validate_experiment
from tests.helpers import commands

ROOT = Path(__file__).resolve().parents[1]
SIMULATE = yaml.safe_load((ROOT / "conf/base/parameters_simulate.yml").read_text())["simulate"]


def _with_camera(**camera):
    data = copy.deepcopy(SIMULATE)
    data["sets"]["Set03"]["camera"].update(camera)
    return data


def test_the_paper_sets_are_valid():
    cfg = validate(Simulate, SIMULATE, "simulate")
    assert sorted(cfg.sets) == ["Set01", "Set02", "Set03", "Set04", "Set05"]
    assert {(c.camera.k1, c.camera.k2) for c in cfg.sets.values()} == {(-0.05, 0.0), (-0.05, 0.01)}


def test_absurd_distortion_names_the_key():
    with pytest.raises(ConfigError) as info:
        validate(Simulate, _with_camera(k1=-5), "simulate")
    text = str(info.value)
    assert text.startswith("simulate.sets.Set03.camera.k1 (k1=-5, k2=0) makes the radial distortion")
    assert "stop increasing at undistorted radius 0.258" in text  # 1 / sqrt(15)


def test_k2_is_blamed_when_k1_alone_is_fine():
    with pytest.raises(ConfigError, match=r"^simulate.sets.Set03.camera.k2 \(k1=-0.05, k2=-0.1\)"):
        validate(Simulate, _with_camera(k2=-0.1), "simulate")


@pytest.mark.parametrize("k1, ok", [(-0.083, True), (-1 / 12, True), (-0.084, False)])
def test_borderline_k1(k1, ok):
    """With k2 = 0 the map never reaches the corner below r = 2 here, and g'(r) = 1 + 3 k1 r^2 vanishes at r = 2
    exactly for k1 = -1/12: milder is invertible on [0, 2), stronger folds before 2."""
    assert (distortion_problem(k1, 0.0) is None) == ok


def test_fold_back_beyond_the_corner_is_rejected():
    """k1 = 1, k2 = -0.3 reaches the corner at r = 0.85 while increasing, then folds back into the image."""
    problem = distortion_problem(1.0, -0.3)
    assert problem and "fold back into the image at undistorted radius 1.89" in problem
    r = np.linspace(0.85, 1.99, 1000)  # the fold is real: g climbs above sqrt(2) and comes back below it
    g = r * (1 + 1.0 * r**2 - 0.3 * r**4)
    assert g.max() > 2 and g[-1] < np.sqrt(2)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("width", True, "simulate.sets.Set03.camera.width must be a valid integer, got True"),
        ("width", "1280", "simulate.sets.Set03.camera.width must be a valid integer, got '1280'"),
        ("width", 1280.0, "simulate.sets.Set03.camera.width must be a valid integer, got 1280.0"),
        ("hfov_deg", "60", "simulate.sets.Set03.camera.hfov_deg must be a valid number, got '60'"),
        ("k1", False, "simulate.sets.Set03.camera.k1 must be a valid number, got False"),
        ("position", [0.0, "-8", 0.0], "simulate.sets.Set03.camera.position.1 must be a valid number, got '-8'"),
    ],
)
def test_camera_numbers_are_strict(key, value, message):
    with pytest.raises(ConfigError) as info:
        validate(Simulate, _with_camera(**{key: value}), "simulate")
    assert message in str(info.value)


def test_ints_are_fine_for_floats():
    cfg = validate(Simulate, _with_camera(hfov_deg=60, k1=0, roll_deg=5), "simulate")
    assert cfg.sets["Set03"].camera.hfov_deg == 60.0 and isinstance(cfg.sets["Set03"].camera.hfov_deg, float)


@pytest.mark.parametrize(
    "path, value, message",
    [
        (("seed",), "2023", "simulate.seed must be a valid integer, got '2023'"),
        (("preview_frames",), True, "simulate.preview_frames must be a valid integer, got True"),
        (("sets", "Set01", "grid", "z", "count"), "50", "simulate.sets.Set01.grid.z.count must be a valid integer"),
        (("sets", "Set01", "grid", "x", "step"), "0.5", "simulate.sets.Set01.grid.x.step must be a valid number"),
        (("sets", "Set01", "object", "width"), True, "simulate.sets.Set01.object.width must be a valid number"),
        (("sets", "Set01", "sigma", "bbox"), "1", "simulate.sets.Set01.sigma.bbox must be a valid number"),
        (("sets", "Set01", "split", "train"), "0.004", "simulate.sets.Set01.split.train must be a valid number"),
    ],
)
def test_other_simulate_numbers_are_strict(path, value, message):
    data = copy.deepcopy(SIMULATE)
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(ConfigError) as info:
        validate(Simulate, data, "simulate")
    assert message in str(info.value)


@pytest.mark.parametrize(
    "experiment, message",
    [
        ({"epochs": 1, "grid": []}, "train.grid is empty ([]): give it axes"),
        ({"epochs": 1, "grid": {}}, "train.grid is empty ({}): give it axes"),
        ({"epochs": 1, "grid": [{"set": ["Set01"], "arch": ["M"]}, {}]}, "train.grid.1 is empty ({})"),
        (
            {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"], "seed": []}},
            "train.grid.seed is an empty list, so the grid has no runs: list at least one value, or remove it to use "
            "the default [0]",
        ),
        (
            {"epochs": 1, "grid": {"set": [], "arch": ["M"]}},
            "train.grid.set is an empty list, so the grid has no runs: list at least one value",
        ),
        ({"epochs": "1", "grid": {"set": ["Set01"], "arch": ["M"]}}, "train.epochs must be a valid integer, got '1'"),
        (
            {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"], "seed": [True]}},
            "train.grid.seed.0 must be a valid integer, got True",
        ),
        (
            {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"], "seed": [0, 2**70]}},
            "train.grid.seed.1 must be a seed from 0 to 4294967295 (2**32 - 1), got 1180591620717411303424",
        ),
    ],
)
def test_empty_grids_and_axes_and_strict_experiment_numbers(experiment, message):
    with pytest.raises(ConfigError) as info:
        validate_experiment("train", experiment)
    assert message in str(info.value)


@pytest.mark.parametrize("seed", [2**70, 2**32, -1])
def test_every_seed_out_of_range_names_the_range_a_seed_may_take(seed):
    """A seed that torch or NumPy would refuse mid-run (torch.manual_seed: an overflow) is a parameter error."""
    from overproj_pipeline.tuning.settings import validate_sweep

    expected = f"must be a seed from 0 to 4294967295 (2**32 - 1), got {seed}"
    with pytest.raises(ConfigError, match=re.escape(f"simulate.seed {expected}")):
        validate(Simulate, {**SIMULATE, "seed": seed}, "simulate")
    sweep = yaml.safe_load((ROOT / "conf/base/parameters_sweep.yml").read_text())["sweep"]
    with pytest.raises(ConfigError, match=re.escape(f"sweep.sampler.seed {expected}")):
        validate_sweep({**sweep, "sampler": {**sweep.get("sampler", {}), "seed": seed}})
    assert validate(Simulate, {**SIMULATE, "seed": 2**32 - 1}, "simulate").seed == 2**32 - 1


# --- overrides: runtime parameters, envs and the project's `kedro run --params` ---------------------------------

BASE = {"train": {"epochs": 5, "grid": {"set": ["Set01"], "arch": ["M"], "seed": [0]}, "overrides": {}}}


def _loader(tmp_path, env_params=None, runtime=None):
    from overproj_pipeline.framework.config_loader import ProjectConfigLoader
    from overproj_pipeline.settings import CONFIG_LOADER_ARGS

    for env, params in (("base", BASE), ("quick", env_params or {"train": {"epochs": 2}})):
        (tmp_path / "conf" / env).mkdir(parents=True, exist_ok=True)
        (tmp_path / "conf" / env / "parameters_train.yml").write_text(yaml.safe_dump(params))
    return ProjectConfigLoader(str(tmp_path / "conf"), env="quick", runtime_params=runtime, **CONFIG_LOADER_ARGS)


def test_settings_use_the_project_loader():
    from overproj_pipeline import settings
    from overproj_pipeline.framework.config_loader import ProjectConfigLoader

    assert settings.CONFIG_LOADER_CLASS is ProjectConfigLoader


def test_the_parameter_files_are_read_once_per_loader_and_each_look_up_is_its_own_copy(tmp_path, monkeypatch):
    from overproj_pipeline.framework.config_loader import OmegaConfigLoader

    reads = []
    original = OmegaConfigLoader._read_raw_config
    monkeypatch.setattr(
        OmegaConfigLoader, "_read_raw_config", lambda self, key: reads.append(key) or original(self, key)
    )
    loader = _loader(tmp_path, runtime={"train.grid.seed": [3]})
    first = loader["parameters"]
    first["train"]["grid"]["seed"].append(4)  # a caller that changes what it got changes no later look-up
    first["train"]["epochs"] = 99
    second = loader["parameters"]
    assert second["train"]["grid"]["seed"] == [3] and second["train"]["epochs"] == 2
    assert reads.count("parameters") == 1
    (tmp_path / "conf/base/catalog.yml").write_text("a:\n  type: pandas.CSVDataset\n  filepath: a.csv\n")
    loader["catalog"], loader["catalog"]  # other keys are read at each look-up, as Kedro does
    assert reads.count("catalog") == 2


def test_dotted_and_nested_runtime_params_both_apply(tmp_path):
    train = _loader(tmp_path, runtime={"train.grid.seed": [0, 1, 2], "train": {"grid": {"arch": ["XS"]}}})[
        "parameters"
    ]["train"]
    assert train["grid"] == {"set": ["Set01"], "arch": ["XS"], "seed": [0, 1, 2]} and train["epochs"] == 2
    with pytest.raises(ConfigError, match=r"train.grid.seed is given twice \(\[1\] and \[2\]\)"):
        _loader(tmp_path, runtime={"train.grid.seed": [1], "train": {"grid": {"seed": [2]}}})


@pytest.mark.parametrize(
    "runtime, message",
    [
        (
            {"train": {"grid": []}},
            "runtime parameter train.grid=[] cannot replace train.grid, which the parameter files define as a mapping",
        ),
        ({"train": {"grid": [{"set": ["Set01"], "arch": ["M"]}]}}, "a list does not merge with a mapping"),
        ({"train": {"grid": {}}}, "runtime parameter train.grid={} would change nothing"),
        (
            {"train": {"grid": {"seed": {}}}},
            "train.grid.seed={} cannot replace train.grid.seed, which the parameter files define as a list",
        ),
    ],
)
def test_runtime_params_that_would_crash_or_do_nothing(tmp_path, runtime, message):
    with pytest.raises(ConfigError) as info:
        _loader(tmp_path, runtime=runtime)["parameters"]
    assert message in str(info.value) and "--params train.grid" in str(info.value)


@pytest.mark.parametrize(
    "env_params, message",
    [
        ({"train": {"grid": {}}}, "quick: train.grid: {} would change nothing"),
        (
            {"train": {"grid": [{"set": ["Set01"], "arch": ["M"]}]}},
            "quick: train.grid: [{'arch': ['M'], 'set': "
            "['Set01']}] cannot replace train.grid, which the parameter files define as a mapping",
        ),
    ],
)
def test_env_overrides_that_would_crash_or_do_nothing(tmp_path, env_params, message):
    with pytest.raises(ConfigError) as info:
        _loader(tmp_path, env_params=env_params)["parameters"]
    assert message in str(info.value) and "train.grid.seed: [0, 1]" in str(info.value)


def test_an_empty_mapping_is_fine_where_base_is_empty_too(tmp_path):
    params = _loader(tmp_path, env_params={"train": {"overrides": {}}}, runtime={"train": {"overrides": {}}})
    assert params["parameters"]["train"]["overrides"] == {}


def _invoke(args, default_map=None):
    from click.testing import CliRunner

    from overproj_pipeline.cli import params_option

    seen = {}
    command = click.Command("run", params=[params_option()], callback=lambda params: seen.update(params=params))
    result = CliRunner().invoke(command, args, default_map=default_map)
    return result, seen.get("params")


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--params", "train.grid.seed=[0,1,2]"], {"train": {"grid": {"seed": [0, 1, 2]}}}),
        (
            ["--params", "simulate.generate=[Set02],train.epochs=1"],
            {"simulate": {"generate": ["Set02"]}, "train": {"epochs": 1}},
        ),
        (
            ["--params", "train.grid.seed=[0,1]", "--params", "train.epochs=3"],
            {"train": {"grid": {"seed": [0, 1]}, "epochs": 3}},
        ),
        (["--params", "a={b: 1, c: [2, 3]},d='x,y'"], {"a": {"b": 1, "c": [2, 3]}, "d": "x,y"}),
        ([], {}),
    ],
)
def test_params_take_lists_and_repeat(args, expected):
    result, params = _invoke(args)
    assert result.exit_code == 0, result.output
    assert params == expected


@pytest.mark.parametrize(
    "args, message",
    [
        (["--params", "train.epochs=1", "--params", "train.epochs=2"], "train.epochs is given twice (1 and 2)"),
        (["--params", "train.epochs=1,train.epochs=2"], "train.epochs is given twice"),
        (["--params", "train.grid=[],train.grid.seed=[1]"], "train.grid is given twice"),
        (["--params", "train.grid.seed=[0,1"], "unclosed bracket in 'train.grid.seed=[0,1'"),
        (["--params", "train.epochs"], "item 'train.epochs' must be key=value"),
    ],
)
def test_bad_or_conflicting_params_fail_loudly(args, message):
    result, params = _invoke(args)
    assert result.exit_code == 2 and params is None
    assert message in result.output


def test_command_line_params_override_the_config_file_key_by_key():
    file_params = {"params": {"train.grid.seed": [0, 1, 2], "train.epochs": 7}}
    result, params = _invoke(["--params", "train.epochs=1"], default_map=file_params)
    assert result.exit_code == 0, result.output
    assert params == {"train": {"grid": {"seed": [0, 1, 2]}, "epochs": 1}}
    result, params = _invoke([], default_map={"params": "train.grid.seed=[4,5],train.epochs=2"})
    assert params == {"train": {"grid": {"seed": [4, 5]}, "epochs": 2}}


@pytest.mark.slow
@pytest.mark.process
def test_the_documented_list_command_trains_three_seeds(project):
    """`kedro run --pipeline=train --env quick --params train.grid.seed=[0,1,2]`, on one small set and arch."""
    kedro = [sys.executable, "-m", "kedro", "run"]
    env = {**os.environ, "KEDRO_DISABLE_TELEMETRY": "true", "OMP_NUM_THREADS": "1"}
    small = "simulate.generate=[Set02],simulate.preview_frames=0,simulate.sets.Set02.grid.z.count=8"
    for args in (
        ["--pipeline=simulate", "--params", small],
        [
            "--pipeline=train",
            "--env",
            "quick",
            "--params",
            "train.grid.seed=[0,1,2]",
            "--params",
            "train.grid.set=[Set02],train.grid.arch=[XS],train.epochs=1,train.progress=false",
        ],
    ):
        done = commands.run(kedro + args, cwd=project, env=env, timeout=600)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    specs = pd.read_csv(project / "data/05_model_input/train/run_specs.csv")
    assert sorted(specs["seed"]) == [0, 1, 2] and set(specs["set"]) == {"Set02"} and set(specs["arch"]) == {"XS"}
    assert set(specs["epochs"]) == {1}
