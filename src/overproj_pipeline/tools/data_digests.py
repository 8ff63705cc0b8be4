"""The simulated sets' committed digests: simulate in a temporary folder and compare with ``results/data_digests.json``.

``python -m overproj_pipeline.tools.data_digests`` simulates every set of ``conf/base`` (the same node and the same
writer as ``kedro run --pipelines=simulate``, previews aside) and compares the sha256 of every data file with the
committed ones; ``--write`` records them instead; ``--matrix`` repeats the check in subprocesses under every numpy
SIMD level, OpenBLAS kernel and thread count and glibc hardware-capability mask that this machine can run
(docs/pipelines.md#the-same-data-on-every-cpu).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from overproj_pipeline.tools.committed import parameters

DIGESTS = Path("results/data_digests.json")

NO_FMA_GLIBC = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX"
# (name, environment) of the settings --matrix runs the check under; each changes which machine code numpy,
# OpenBLAS or glibc's libm runs, never what the simulator computes.
MATRIX = [
    ("native", {}),
    ("numpy baseline X86_V2 (no AVX2/FMA loops)", {"NPY_DISABLE_CPU_FEATURES": "X86_V3"}),
    ("OpenBLAS Prescott kernel", {"OPENBLAS_CORETYPE": "Prescott"}),
    ("OpenBLAS Sandybridge kernel", {"OPENBLAS_CORETYPE": "Sandybridge"}),
    ("OpenBLAS Haswell kernel, 1 thread", {"OPENBLAS_CORETYPE": "Haswell", "OPENBLAS_NUM_THREADS": "1"}),
    ("OpenBLAS Zen kernel, 2 threads", {"OPENBLAS_CORETYPE": "Zen", "OPENBLAS_NUM_THREADS": "2"}),
    (
        "numpy baseline, OpenBLAS Prescott, 1 thread at once",
        {"NPY_DISABLE_CPU_FEATURES": "X86_V3", "OPENBLAS_CORETYPE": "Prescott", "OPENBLAS_NUM_THREADS": "1"},
    ),
    ("glibc without its AVX2/FMA variants (a CPU without FMA3)", {"GLIBC_TUNABLES": NO_FMA_GLIBC}),
]
# Where the guarantee ends, measured: glibc's sin and cos have FMA and SSE2 variants, picked by the CPU, that round
# some values differently; only Set04's yaw range (+-30 degrees) reaches them (112 cos and 785 sin values of its
# 608,000), and only its pose tables keep all the bits (the annotation files round the pixels).
EXPECTED_DIFFERENT = {
    NO_FMA_GLIBC: {f"Set04/{mode}/poses.parquet" for mode in ("no_dev", "bbox_dev", "proj_dev", "both_dev")}
}


def set_digest(files: dict[str, str]) -> str:
    """One sha256 over a set's data files (their relative paths and sha256, sorted)."""
    return hashlib.sha256("".join(f"{rel}\0{sha}\n" for rel, sha in sorted(files.items())).encode()).hexdigest()


def simulated_digests(root: Path = Path("."), sets: list[str] | None = None) -> dict[str, dict]:
    """``{set: {"files": {rel: sha256}, "digest": sha256}}`` of a fresh simulation of ``root``'s base config."""
    from overproj_pipeline.framework.datasets.simulated import SimulatedSetDataset
    from overproj_pipeline.pipelines.simulate.nodes import simulate_sets

    cfg = dict(parameters(root)["simulate"])
    cfg.update(generate=sets, preview_frames=0)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, data in simulate_sets(cfg).items():
            folder = Path(tmp) / name
            folder.mkdir()
            SimulatedSetDataset(str(folder)).write_files(folder, data)
            files = json.loads((folder / "manifest.json").read_text())["files"]
            files = {rel: sha for rel, sha in files.items() if not rel.startswith("previews/")}
            out[name] = {"files": files, "digest": set_digest(files)}
    return out


def committed(root: Path = Path(".")) -> dict:
    return json.loads((Path(root) / DIGESTS).read_text())


def differences(expected: dict[str, dict], actual: dict[str, dict]) -> list[str]:
    """One line per set or file whose digest differs (empty when all agree)."""
    lines = []
    for name in sorted(set(expected) | set(actual)):
        want, got = expected.get(name, {}).get("files", {}), actual.get(name, {}).get("files", {})
        for rel in sorted(set(want) | set(got)):
            if want.get(rel) != got.get(rel):
                lines.append(f"{name}/{rel}: committed {want.get(rel)}, simulated {got.get(rel)}")
    return lines


MODES = ("no_dev", "bbox_dev", "proj_dev", "both_dev")
# committed files without run keys, and the data their rows came from (their provenance's sources say where they ran)
UNKEYED = {
    "results/beyond": {
        name: "canonical (the beyond run of 2026-12-24 at cd54ea6 on the AVX-512 AMD machine, native numerics)"
        for name in ("baselines.csv", "limit.csv", "recipe.csv", "seeds.csv", "ct_paired.csv", "data_rich.csv")
    },
    "results/regression": {
        "power.csv": "canonical (the probes train on tests/regression/probe_data.csv: Set01 both_dev of the canonical "
        "data, its train split and the first 300 val and test poses, as power.make_probe_data takes them)",
    },
    "results/sweep": {
        "studies.csv": "canonical (XS-L, M/mhoe and linear ran on the AVX2 AMD machine, XL on the AVX-512 one)",
        "trials.csv": "canonical (XS-L, M/mhoe and linear ran on the AVX2 AMD machine, XL on the AVX-512 one)",
    },
}


def part_digests(sets: dict[str, dict]) -> dict[str, str]:
    """``{set/mode: digest}`` as a run key takes it (framework.datasets.simulated: the poses' and camera's sha256)."""
    from overproj_pipeline.framework.datasets.simulated import content_digest

    return {
        f"{name}/{mode}": content_digest(record["files"][f"{mode}/poses.parquet"], record["files"]["camera.json"])
        for name, record in sets.items()
        for mode in MODES
        if f"{mode}/poses.parquet" in record["files"]
    }


def rows_on_other_data(table, parts: dict[str, str]) -> list[str]:
    """Run names of a committed results table whose run key is not the one of its spec on the canonical data (with
    native or portable numerics, whichever this process runs)."""
    from overproj_pipeline.core.experiment import PARAM_FIELDS
    from overproj_pipeline.core.numerics import CHOICES
    from overproj_pipeline.core.runs import run_key

    other = []
    for row in table.to_dict("records"):
        spec = {f: row[f] for f in PARAM_FIELDS}
        spec |= {f: bool(spec[f]) for f in ("transform", "batch_norm")}
        spec |= {f: int(spec[f]) for f in ("seed", "batch_size", "epochs")}
        digest = parts.get(f"{row['set']}/{row['mode']}", "")
        if row["run_key"] not in {run_key(spec, digest, "train", mode) for mode in CHOICES}:
            other.append(str(row["run_name"]))
    return other


def annotate_provenance(root: Path = Path(".")) -> dict[str, dict]:
    """Write into each ``provenance.json`` under ``results/`` the canonical data digests and which committed rows
    were made on other data; returns ``{folder: that record}``."""
    import pandas as pd

    sets = committed(root)["sets"]
    parts = part_digests(sets)
    out = {}
    for prov in sorted((Path(root) / "results").rglob("provenance.json")):
        folder = prov.parent
        record = {
            "data_digests": {name: v["digest"] for name, v in sorted(sets.items())},
            "data_digests_file": str(DIGESTS),
            "rows_on_other_data": {},
            "rows_on_canonical_data": {},
        }
        for csv in sorted(folder.glob("*.csv")):
            table = pd.read_csv(csv)
            if "run_key" in table.columns:
                other = rows_on_other_data(table, parts)
                record["rows_on_other_data"][csv.name] = other
                record["rows_on_canonical_data"][csv.name] = len(table) - len(other)
        rel = folder.relative_to(root).as_posix()
        if rel in UNKEYED:
            record["files_without_run_keys"] = UNKEYED[rel]
        data = json.loads(prov.read_text())
        own = data.get("data_digest")  # an export that records the digest of each (set, mode) its runs read
        if isinstance(own, dict):
            record["parts_on_other_data"] = sorted(k for k, v in own.items() if parts.get(k) != v)
        data["data"] = record
        prov.write_text(json.dumps(data, indent=1) + "\n")
        out[rel] = record
    return out


def _machine() -> dict:
    import numpy as np

    cpu = next(
        (
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if "model name" in line
        ),
        platform.processor(),
    )
    features = np._core._multiarray_umath.__cpu_features__  # noqa: SLF001 -- numpy exposes no public list
    return {"cpu": cpu, "avx512f": bool(features.get("AVX512F")), "libc": "-".join(platform.libc_ver())}


def _matrix(root: Path) -> int:
    """The check under each setting of :data:`MATRIX`: 0 when each gives the committed digests, or differs in
    exactly the files :data:`EXPECTED_DIFFERENT` states."""
    failed = 0
    for name, env in MATRIX:
        run = subprocess.run(
            [sys.executable, "-m", "overproj_pipeline.tools.data_digests"],
            cwd=root,
            env={**os.environ, **env},
            capture_output=True,
            text=True,
        )
        differ = {line.split(":", 1)[0] for line in run.stdout.splitlines() if ": committed " in line}
        expected = EXPECTED_DIFFERENT.get(env.get("GLIBC_TUNABLES"), set())
        ok = differ == expected and run.returncode == (1 if expected else 0)
        failed += not ok
        verdict = "same" if not differ else f"{len(differ)} files differ, as stated" if ok else "DIFFERENT"
        print(f"{verdict}: {name} {env}" + (f" ({', '.join(sorted(differ))})" if differ else ""))
        if not ok:
            print(run.stdout[-2000:] + run.stderr[-2000:])
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("."))
    parser.add_argument("--write", action="store_true", help=f"record the digests in {DIGESTS}")
    parser.add_argument("--matrix", action="store_true", help="check under every SIMD, BLAS and libm setting")
    parser.add_argument(
        "--provenance", action="store_true", help="record in results/*/provenance.json which rows used other data"
    )
    args = parser.parse_args(argv)
    if args.matrix:
        return _matrix(args.root)
    if args.provenance:
        for folder, record in annotate_provenance(args.root).items():
            counts = {
                k: f"{len(v)} other, {record['rows_on_canonical_data'][k]} canonical"
                for k, v in record["rows_on_other_data"].items()
            }
            if "parts_on_other_data" in record:
                counts["(set, mode) digests on other data"] = record["parts_on_other_data"]
            print(folder, counts)
        return 0
    actual = simulated_digests(args.root)
    if args.write:
        record = {"machine": _machine(), "sets": actual}
        (args.root / DIGESTS).write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        print(f"wrote {args.root / DIGESTS}: " + ", ".join(f"{k} {v['digest'][:12]}" for k, v in actual.items()))
        return 0
    diff = differences(committed(args.root)["sets"], actual)
    for line in diff:
        print(line)
    print(f"{len(diff)} of {sum(len(v['files']) for v in actual.values())} data files differ from {DIGESTS}")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
