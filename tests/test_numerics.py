"""Native and portable numerics: where the setting comes from, that it is in place before torch loads, and the run
keys and tags that carry it."""

from __future__ import annotations

import os
import subprocess
import sys

import pandas as pd
import pytest

from overproj_pipeline.core import numerics
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.experiment import PARAM_FIELDS
from overproj_pipeline.core.runs import run_key
from overproj_pipeline.framework.hooks import check_numerics
from overproj_pipeline.tools import data_digests
from tests.helpers import ROOT


def test_where_the_setting_comes_from(tmp_path, monkeypatch):
    monkeypatch.delenv(numerics.VAR, raising=False)
    (tmp_path / "conf/base").mkdir(parents=True)
    (tmp_path / "conf/ci").mkdir()
    (tmp_path / "conf/base/parameters.yml").write_text("numerics: native\n")
    (tmp_path / "conf/ci/parameters.yml").write_text("numerics: portable\n")
    assert numerics.requested(["kedro", "run"], tmp_path)[0] == "native"
    assert numerics.requested(["kedro", "run", "--env", "ci"], tmp_path) == (
        "portable",
        str(tmp_path / "conf/ci/parameters.yml"),
    )
    assert numerics.requested(["kedro", "run", "--params", "train.epochs=3,numerics=portable"], tmp_path)[0] == (
        "portable"
    )
    monkeypatch.setenv(numerics.VAR, "native")
    assert numerics.requested(["kedro", "run", "--env", "ci"], tmp_path) == ("native", f"${numerics.VAR}")
    monkeypatch.setenv(numerics.VAR, "fast")
    with pytest.raises(numerics.NumericsError, match=r"numerics must be one of \['native', 'portable'\], got 'fast'"):
        numerics.requested([], tmp_path)


def test_portable_is_in_place_before_torch_loads():
    code = "import overproj_pipeline, torch; print(torch.backends.cpu.get_cpu_capability(), torch.get_num_threads())"
    clean = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV and k != numerics.VAR}
    portable = subprocess.run(
        [sys.executable, "-c", code], env={**clean, numerics.VAR: "portable"}, capture_output=True, text=True
    )
    native = subprocess.run(
        [sys.executable, "-c", code], env={**clean, numerics.VAR: "native"}, capture_output=True, text=True
    )
    assert portable.stdout.split() == ["DEFAULT", "1"], portable.stderr[-2000:]
    assert native.stdout.split()[0] != "DEFAULT" or "avx2" not in open("/proc/cpuinfo").read()


NUMPY_TARGETS = (
    "import overproj_pipeline, numpy; from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__; "
    "print(sorted(t for t in __cpu_dispatch__ if __cpu_features__.get(t)))"
)


def test_portable_runs_numpy_at_its_baseline_whatever_the_cpu_offers():
    """numpy's dispatched kernels above its baseline (AVX2, AVX-512) give other last bits (the camera fit moved on
    an AVX-512 machine): a portable process has every dispatch target off, a value of the user's own included."""
    clean = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV and k != numerics.VAR}
    out = {}
    for mode, extra in (("portable", {}), ("portable", {"NPY_DISABLE_CPU_FEATURES": ""}), ("native", {})):
        done = subprocess.run(
            [sys.executable, "-c", NUMPY_TARGETS], env={**clean, **extra, numerics.VAR: mode}, capture_output=True
        )
        assert done.returncode == 0, done.stderr[-2000:]
        out.setdefault(mode, []).append(done.stdout.decode().strip())
    assert out["portable"] == ["[]", "[]"], out
    if "avx2" in open("/proc/cpuinfo").read():
        assert "X86_V3" in out["native"][0]  # native numerics leave numpy's own choice


def test_portable_chosen_after_numpy_loaded_is_refused():
    clean = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV and k != numerics.VAR}
    code = "import numpy, os; os.environ['OVERPROJ_NUMERICS'] = 'portable'; import overproj_pipeline"
    done = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True)
    assert done.returncode != 0 and "portable must be chosen before numpy loads" in done.stderr, done.stderr[-2000:]
    code = "import numpy, os; os.environ.update({'OVERPROJ_NUMERICS': 'portable', **" + repr(numerics.PORTABLE_ENV)
    code += "}); from overproj_pipeline.core import numerics; numerics.verify_numpy()"
    done = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True)
    if "avx2" in open("/proc/cpuinfo").read():  # numpy loaded first runs its AVX2 kernels: the start check says so
        assert done.returncode != 0 and "numpy runs its X86_V3" in done.stderr, done.stderr[-2000:]


def test_portable_processes_compile_into_a_cache_of_their_own(tmp_path):
    """Inductor's cache key leaves out the CPU capability: a portable process that hits a natively compiled graph
    fails to build it (seen in CI), so portable and native compile into different caches."""
    code = "import overproj_pipeline, torch._inductor.config as c; from torch._inductor.runtime.cache_dir_utils "
    code += "import cache_dir; print(cache_dir())"
    clean = {k: v for k, v in os.environ.items() if k not in {*numerics.PORTABLE_ENV, numerics.VAR}}
    clean.pop(numerics.INDUCTOR_CACHE_VAR, None)
    dirs = {
        mode: subprocess.run(
            [sys.executable, "-c", code], env={**clean, numerics.VAR: mode}, capture_output=True, text=True
        ).stdout.strip()
        for mode in numerics.CHOICES
    }
    assert dirs["portable"] == numerics.portable_inductor_cache() and dirs["native"] != dirs["portable"], dirs


def test_the_start_check_refuses_a_setting_that_came_too_late(monkeypatch):
    assert numerics.current() == "portable"  # the suite's (tests/conftest.py)
    check_numerics({"numerics": "native"})  # $OVERPROJ_NUMERICS=portable wins over the parameter
    monkeypatch.delenv(numerics.VAR)
    with pytest.raises(ConfigError, match="parameter numerics is 'native' but this process runs 'portable'"):
        check_numerics({"numerics": "native"})
    with pytest.raises(ConfigError, match="expected one of"):
        check_numerics({"numerics": "fastest"})


def test_a_portable_key_says_so_and_a_native_key_is_unchanged(monkeypatch):
    """A committed row trained natively on the canonical data keeps its key under native numerics."""
    table = pd.read_csv(ROOT / "results/paper_fidelity/ablation_deviations.csv")
    parts = data_digests.part_digests(data_digests.committed(ROOT)["sets"])
    row = table[(table["set"] == "Set02") & (table["arch"] == "XS")].iloc[0].to_dict()
    spec = {f: row[f] for f in PARAM_FIELDS} | {
        "transform": bool(row["transform"]),
        "batch_norm": bool(row["batch_norm"]),
    }
    digest = parts[f"{row['set']}/{row['mode']}"]
    portable_key = run_key(spec, digest, "train")
    for k in numerics.PORTABLE_ENV:
        monkeypatch.delenv(k, raising=False)
    assert numerics.current() == "native"
    assert run_key(spec, digest, "train") == row["run_key"] != portable_key
