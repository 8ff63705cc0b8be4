"""Benchmark of the annotation reader: the time and peak memory to read a set whose train file has ``--rows``
objects (public JSON format, one labelled object per frame), in a fresh process.

    python -m overproj_pipeline.tools.bench_annotations --rows 1000000
    # last line: file_mb=<float> rows=<int> seconds=<float> cpu_seconds=<float> peak_rss_mb=<float> start_rss_mb=<float>

The set is read without the size limit (``max_file_mb`` of the catalog), as the pipeline reads it otherwise;
``seconds`` is wall-clock time, ``cpu_seconds`` the reading process's CPU time (the same on a busy machine).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WIDTH, HEIGHT = 1280, 720


def write_split(path: Path, rows: int, seed: int, prefix: str) -> None:
    """A split file of ``rows`` frames with one labelled object each, written frame by frame (distinct boxes)."""
    rng = np.random.default_rng(seed)
    x_l, y_t = rng.uniform(0, 600, rows), rng.uniform(0, 300, rows)
    w, h = rng.uniform(20, 600, rows), rng.uniform(20, 400, rows)
    px, py = x_l + w / 2, np.minimum(y_t + h + rng.uniform(0, 100, rows), HEIGHT - 1)
    with open(path, "w") as f:
        f.write("{")
        for i in range(rows):
            name = f"{prefix}_{i:07d}"
            frame = {
                "image_path": f"frames/{name}.png",
                "image_dimensions": {"width": WIDTH, "height": HEIGHT},
                "objects": [
                    {
                        "id": 0,
                        "bbox_coords": {
                            "x_l": float(x_l[i]),
                            "y_t": float(y_t[i]),
                            "x_r": float(x_l[i] + w[i]),
                            "y_b": float(y_t[i] + h[i]),
                        },
                        "projection": {"x": float(px[i]), "y": float(py[i])},
                    }
                ],
                "any_labelled": True,
            }
            f.write(("," if i else "") + json.dumps(name) + ": " + json.dumps(frame))
        f.write("}")


def write_set(folder: Path, rows: int, other_rows: int = 1000) -> Path:
    """A set folder: ``rows`` objects in train, ``other_rows`` in val and in test."""
    folder.mkdir(parents=True, exist_ok=True)
    for seed, (split, n) in enumerate((("train", rows), ("val", other_rows), ("test", other_rows))):
        write_split(folder / f"coordinates_{split}.json", n, seed, split)
    return folder


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def read(folder: Path) -> dict:
    """Read the set as the pipeline does (the table and its digest), in this process: rows, seconds, peak RSS."""
    from overproj_pipeline.framework.datasets import AnnotationSetsDataset

    start_rss, start, cpu = _rss_mb(), time.perf_counter(), time.process_time()
    part = AnnotationSetsDataset(str(folder.parent), max_file_mb=None).load()[folder.name]()
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    rows = len(part["table"])
    return {"rows": rows, "seconds": seconds, "cpu_seconds": cpu, "peak_rss_mb": _rss_mb(), "start_rss_mb": start_rss}


def bench(rows: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_set(Path(tmp) / "BenchSet", rows)
        size = (folder / "coordinates_train.json").stat().st_size / 2**20
        done = subprocess.run(
            [sys.executable, "-m", "overproj_pipeline.tools.bench_annotations", "--read", str(folder)],
            capture_output=True,
            text=True,
            check=True,
        )
        return {"file_mb": size, **json.loads(done.stdout.strip().splitlines()[-1])}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=1_000_000, help="objects in the train file")
    parser.add_argument("--read", type=Path, help=argparse.SUPPRESS)  # the child process: read this set folder
    args = parser.parse_args(argv)
    if args.read:
        print(json.dumps(read(args.read)))
        return
    result = bench(args.rows)
    print(" ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in result.items()))


if __name__ == "__main__":
    main()
