"""Throughput (Table 12): the timing, the table and its Markdown, the ONNX export, the parameters, the CLI."""

from __future__ import annotations

import json
import logging
import re

import numpy as np
import pandas as pd
import pytest
import torch

import overproj_pipeline  # noqa: F401  (first: it sets the CPU policy before torch loads)
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting import table12
from overproj_pipeline.throughput import measure, settings as tp_settings, timing
from overproj_pipeline.tools import throughput as throughput_cli
from tests.helpers.throughput import checkpoint, model_inputs

PAPER = {
    table12.PAPER: {
        "archs": ["XS", "S", "M", "L", "XL"],
        **{
            str(b): {"APT_batch": [0.05] * 5, "APT_sample": [0.05 / b] * 5, "throughput": [b * 20.0, 1, 1, 1, 1]}
            for b in (1, 16, 256, 4096, 65536)
        },
    }
}


def subjects(*archs: str) -> list[dict]:
    ckpts = {checkpoint(a)["run_name"]: checkpoint(a) for a in archs}
    return timing.select(ckpts, model_inputs(), {"arch": list(archs), "seed": [0]})


TINY = {
    "backends": ["torch_eager", "torch_compile", "onnxruntime", "onnxruntime_chunked"],
    "batch_sizes": [1, 16],
    "threads": [1],
    "warmup": 1,
    "iterations": 5,
    "serve": {"enabled": False},
}


@pytest.fixture(scope="module")
def tiny_table() -> pd.DataFrame:
    return measure.measure(subjects("XS"), tp_settings.config(TINY))


@pytest.mark.slow
@pytest.mark.process
def test_tiny_run_gives_a_well_formed_table(tiny_table):
    t = tiny_table
    assert sorted(zip(t["backend"], t["batch"])) == sorted((b, n) for b in TINY["backends"] for n in (1, 16))
    assert (t["arch"] == "XS").all() and (t["threads"] == 1).all() and (t["iterations"] == 5).all()
    assert (t["apt_batch_ms"] > 0).all() and np.isfinite(t["samples_per_ms"]).all()
    assert np.allclose(t["samples_per_ms"], t["batch"] / t["apt_batch_ms"])
    assert np.allclose(t["apt_sample_ms"], t["apt_batch_ms"] / t["batch"])
    assert (t["apt_batch_q25_ms"] <= t["apt_batch_ms"]).all() and (t["apt_batch_ms"] <= t["apt_batch_q75_ms"]).all()
    compiled = t["backend"] == "torch_compile"
    assert (t.loc[compiled, "compile_s"] > 0).all() and t.loc[~compiled, "compile_s"].isna().all()
    assert (t["cpu"].str.len() > 0).all() and (t["torch"] == torch.__version__).all()
    assert (t["onnxruntime"].str.len() > 0).all() and (t["cores"] >= 1).all()
    onnx = t["backend"].str.startswith("onnxruntime")
    assert (t.loc[onnx, "onnx_max_diff"] <= 1e-5).all() and t.loc[~onnx, "onnx_max_diff"].isna().all()


@pytest.mark.slow
@pytest.mark.process
def test_table12_markdown_puts_the_paper_beside_ours(tiny_table, tmp_path):
    tiny_table.to_csv(tmp_path / "t.csv", index=False)  # as the report step reads it back
    md = table12.table12_markdown(pd.read_csv(tmp_path / "t.csv"), PAPER)
    assert re.search(r"\| XS +\| 16 +\| 320 +\| [\d.,]+ \[", md)  # the paper's samples per ms beside ours
    for label in ("torch_eager (1t)", "torch_compile (1t)", "onnxruntime_chunked (1t)", "Fastest CPU backend"):
        assert label in md
    assert tiny_table["cpu"].iloc[0] in md and "Compile time" in md and "Served MLflow" not in md


def test_winners_and_ratio_to_eager():
    rows = [
        {"arch": "XS", "batch": 4, "backend": b, "device": "cpu", "threads": 1, "samples_per_ms": v}
        for b, v in (("torch_eager", 10.0), ("onnxruntime", 30.0), ("torch_compile", 20.0))
    ]
    table = table12.winners(pd.DataFrame(rows))
    assert table.to_dict("records") == [
        {
            "arch": "XS",
            "batch": 4,
            "fastest": "onnxruntime (1t)",
            "samples per ms": "30",
            "× eager (same threads)": "3.00",
        }
    ]


def test_cell_is_in_the_papers_units():
    c = timing.cell(np.array([1.0, 2.0, 3.0, 4.0, 100.0]), 1000)
    assert c["apt_batch_ms"] == 3.0 and c["apt_sample_ms"] == 0.003 and c["samples_per_ms"] == pytest.approx(1000 / 3)
    assert (c["apt_batch_q25_ms"], c["apt_batch_q75_ms"], c["apt_batch_mean_ms"]) == (2.0, 4.0, 22.0)
    assert c["samples_per_ms_q25"] == 250.0 and c["samples_per_ms_q75"] == 500.0


def test_time_calls_times_each_call_after_the_warmup():
    calls, syncs = [], []
    ms = timing.time_calls(lambda: calls.append(1), 3, 7, lambda: syncs.append(1))
    assert len(ms) == 7 and len(calls) == 10 and len(syncs) == 8 and (ms >= 0).all()


@pytest.mark.slow
def test_onnx_export_agrees_with_pytorch():
    (subject,) = subjects("M")
    model = timing.subject_model(subject)
    session = measure.ort_session(measure.onnx_bytes(model, 17), 1, tp_settings.Onnx())
    assert measure.check_onnx(model, session, subject["X_test"], 1e-5, "M") <= 1e-5
    runner = measure.Backends(subject, tp_settings.config({**TINY, "backends": ["onnxruntime_chunked"]}))
    x = np.ascontiguousarray(np.resize(subject["X_test"], (45, 4)), dtype=np.float32)
    whole, chunked = runner._ort_call(x, 1, len(x))[0](), runner._ort_call(x, 1, 7)[0]()  # 6 slices of 7, one of 3
    assert np.array_equal(whole, chunked) and np.abs(whole - model(torch.from_numpy(x)).numpy()).max() <= 1e-5
    with torch.no_grad():
        model.net[0].bias += 1e-3  # PyTorch's weights no longer those exported
    with pytest.raises(ValueError, match=r"M: the ONNX Runtime output differs from PyTorch .*throughput.onnx.atol"):
        measure.check_onnx(model, session, subject["X_test"], 1e-5, "M")


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present: the CUDA backends run")
def test_cuda_backends_are_skipped_with_a_log_line(caplog):
    cfg = tp_settings.config({**TINY, "backends": ["torch_eager", "cuda_eager", "cuda_compile"], "batch_sizes": [2]})
    with caplog.at_level(logging.INFO, logger="overproj_pipeline.throughput.measure"):
        table = measure.measure(subjects("XS"), cfg)
    assert table["backend"].tolist() == ["torch_eager"]
    assert "cuda_eager, cuda_compile skipped: torch.cuda.is_available() is False" in caplog.text


def test_select_takes_one_ok_run_per_architecture():
    ckpts = {
        c["run_name"]: c
        for c in (
            checkpoint("XS"),
            checkpoint("S"),
            checkpoint("S", seed=1),
            checkpoint("M", status="failed"),
            checkpoint("L", set_name="Set02"),
        )
    }
    picked = timing.select(
        ckpts, {**model_inputs(), **model_inputs(set_name="Set02")}, {"set": "Set01", "arch": ["S", "XS"], "seed": [0]}
    )
    assert [(s["arch"], s["run_name"]) for s in picked] == [
        ("S", "S-Set01-both_dev-s0"),
        ("XS", "XS-Set01-both_dev-s0"),
    ]
    with pytest.raises(ValueError, match=r"asks for M, .*M/Set01 \(run M-Set01-both_dev-s0: status failed\)"):
        timing.select(ckpts, model_inputs(), {"set": "Set01", "arch": ["S", "XS", "M"], "seed": [0]})
    with pytest.raises(ValueError, match=r"throughput.where selects several runs of architecture S"):
        timing.select(ckpts, model_inputs(), {"arch": ["S"]})
    with pytest.raises(ValueError, match=r"throughput.where .* selects none .*`kedro run --pipelines=train`"):
        timing.select(ckpts, model_inputs(), {"arch": ["XL"]})


@pytest.mark.parametrize(
    "params, message",
    [
        ({"batch_sizes": [16, 0]}, "throughput.batch_sizes.1 must be greater than or equal to 1"),
        ({"backends": ["tensorrt"]}, "throughput.backends.0 must be 'torch_eager'"),
        ({"threads": []}, "throughput.threads must not be empty"),
        ({"iterations": 0}, "throughput.iterations must be greater than or equal to 1"),
        ({"warmup": True}, "throughput.warmup must be a valid integer"),
        ({"compile": {"options": {"freezeing": True}}}, "throughput.compile.options names unknown Inductor setting"),
        ({"onnx": {"optimization": "max"}}, "throughput.onnx.optimization must be 'disable'"),
        ({"serve": {"requests": 0}}, "throughput.serve.requests must be greater than or equal to 1"),
        ({"where": {"arch": ["XXL"]}}, "throughput.where.arch.0"),
        ({"repeats": 3}, "throughput.repeats is not a known parameter"),
        ({"threads": [1, 2, 1]}, "throughput.threads repeats a value"),
    ],
)
def test_bad_parameters_name_their_key(params, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        tp_settings.config(params)


def test_defaults_are_the_papers_protocol():
    cfg = tp_settings.config({})
    assert (cfg.batch_sizes, cfg.warmup, cfg.iterations) == ([1, 16, 256, 4096, 65536], 10, 100)
    assert cfg.where.arch == ["XS", "S", "M", "L", "XL"] and cfg.serve.sizes == [1, 1000] and cfg.serve.requests == 200


def test_command_line_times_the_stored_checkpoints(tmp_path, capsys):
    (tmp_path / "06_models/train").mkdir(parents=True)
    (tmp_path / "05_model_input/train/Set01/both_dev").mkdir(parents=True)
    (tmp_path / "01_raw").mkdir()
    (tmp_path / "01_raw/paper_tables.json").write_text(json.dumps(PAPER))
    ckpt = checkpoint("XS")
    torch.save(ckpt, tmp_path / f"06_models/train/{ckpt['run_name']}.pt")
    np.savez(tmp_path / "05_model_input/train/Set01/both_dev/ct.npz", **model_inputs()["Set01/both_dev/ct"])
    throughput_cli.main(
        [
            "--data",
            str(tmp_path),
            "--backends",
            "torch_eager",
            "--batch",
            "4096",
            "--threads",
            "1",
            "--warmup",
            "1",
            "--iterations",
            "3",
        ]
    )
    out = capsys.readouterr().out
    assert "torch_eager (1t)" in out and re.search(r"\| XS +\| 4096 +\| 81,920 +\| [\d.,]+ \[", out)
    assert float(out.strip().splitlines()[-1].removeprefix("samples_per_ms=")) > 0
