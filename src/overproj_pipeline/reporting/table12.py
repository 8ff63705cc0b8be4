"""Table 12 (inference speed) as Markdown beside the paper's values, and the fastest backend per batch size."""

from __future__ import annotations

import numpy as np
import pandas as pd

from overproj_pipeline.throughput.settings import SERVE

PAPER = "table12_throughput_rtx3080_laptop"
METRICS = {
    "samples_per_ms": "Samples per ms (higher is better)",
    "apt_batch_ms": "APT per batch (ms)",
    "apt_sample_ms": "APT per sample (ms)",
}
SPREAD = {
    "samples_per_ms": ("samples_per_ms_q25", "samples_per_ms_q75"),
    "apt_batch_ms": ("apt_batch_q25_ms", "apt_batch_q75_ms"),
}
PAPER_KEYS = {"samples_per_ms": "throughput", "apt_batch_ms": "APT_batch", "apt_sample_ms": "APT_sample"}


def _num(v: float) -> str:
    if not np.isfinite(v):
        return "–"
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}" if v != 0 else "0"  # never "-0"


def paper_value(paper_tables: dict, arch: str, batch: int, metric: str) -> float:
    table = paper_tables.get(PAPER, {})
    try:
        return float(table[str(batch)][PAPER_KEYS[metric]][table["archs"].index(arch)])
    except (KeyError, ValueError, IndexError, TypeError):
        return float("nan")


def _label(row) -> str:
    return f"{row['backend']} ({int(row['threads'])}t)"


def _md(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True)


def table12_markdown(table: pd.DataFrame, paper_tables: dict) -> str:
    """Our cells (median [quartiles]) beside the paper's (RTX 3080 laptop GPU), the winners, serving latency and
    compile times, as Markdown; works on the table as written and as read back from MLflow."""
    table = table.copy()
    for c in table.columns:
        if c not in ("arch", "backend", "device", "cpu", "torch", "onnxruntime", "gpu", "run_name", "model_run_id"):
            table[c] = pd.to_numeric(table[c], errors="coerce")
    timed, served = table[table["backend"] != SERVE], table[table["backend"] == SERVE]
    first = table.iloc[0]
    gpu = first.get("gpu") if isinstance(first.get("gpu"), str) and first.get("gpu") else "none"
    parts = [
        f"**Table 12: inference speed.** Machine: {first['cpu']}, {int(first['cores'])} cores (1-min load "
        f"{first['load_avg']:g} at the start), torch {first['torch']}, onnxruntime {first['onnxruntime'] or '–'}"
        f", GPU {gpu}. A cell is the median of {int(timed['iterations'].max()) if len(timed) else 0} timed "
        f"calls (after {int(table['warmup'].max())} warm-up) [quartiles]; `(Nt)` = N threads. Paper: RTX 3080 "
        "laptop GPU, mean of 100 iterations."
    ]
    labels = list(dict.fromkeys(_label(r) for _, r in timed.iterrows()))
    keys = list(dict.fromkeys(zip(timed["arch"], timed["batch"])))
    for metric, title in METRICS.items():
        rows = []
        for arch, batch in keys:
            row = {
                "arch": arch,
                "batch": int(batch),
                "paper (GPU)": _num(paper_value(paper_tables, arch, batch, metric)),
            }
            part = timed[(timed["arch"] == arch) & (timed["batch"] == batch)]
            for _, r in part.iterrows():
                low, high = SPREAD.get(metric, (None, None))
                spread = f" [{_num(r[low])}–{_num(r[high])}]" if low else ""
                row[_label(r)] = _num(r[metric]) + spread
            rows.append(row)
        parts.append(f"### {title}\n\n" + _md(pd.DataFrame(rows, columns=["arch", "batch", "paper (GPU)", *labels])))
    parts.append("### Fastest CPU backend per batch size\n\n" + _md(winners(timed)))
    if len(served):
        latency = served.assign(
            boxes=served["batch"].astype(int),
            p50_ms=served["apt_batch_ms"].map(_num),
            p99=served["p99_ms"].map(_num),
            samples_per_ms=served["samples_per_ms"].map(_num),
        )
        parts.append(
            "### Served MLflow model (`mlflow models serve`, 127.0.0.1): latency per request (ms)\n\n"
            + _md(
                latency[["arch", "threads", "boxes", "p50_ms", "p99", "samples_per_ms"]].rename(
                    columns={"p50_ms": "p50", "samples_per_ms": "samples per ms"}
                )
            )
        )
    compiled = timed.dropna(subset=["compile_s"])
    if len(compiled):
        parts.append(
            "### Compile time (s: the first call per batch size and thread count, outside the timed loop)"
            "\n\n"
            + _md(
                compiled.pivot_table(index=["arch", "backend", "threads"], columns="batch", values="compile_s")
                .round(1)
                .reset_index()
            )
        )
    return "\n\n".join(parts) + "\n"


def winners(timed: pd.DataFrame) -> pd.DataFrame:
    """Per (arch, batch): the CPU backend with most samples per ms, and its ratio to eager torch (same threads)."""
    cpu_rows = timed[timed["device"] == "cpu"]
    out = []
    for (arch, batch), part in cpu_rows.groupby(["arch", "batch"], sort=False):
        best = part.loc[part["samples_per_ms"].idxmax()]
        eager = part[(part["backend"] == "torch_eager") & (part["threads"] == best["threads"])]
        ratio = best["samples_per_ms"] / eager["samples_per_ms"].iloc[0] if len(eager) else float("nan")
        out.append(
            {
                "arch": arch,
                "batch": int(batch),
                "fastest": _label(best),
                "samples per ms": _num(best["samples_per_ms"]),
                "× eager (same threads)": f"{ratio:.2f}" if np.isfinite(ratio) else "–",
            }
        )
    return pd.DataFrame(out, columns=["arch", "batch", "fastest", "samples per ms", "× eager (same threads)"])
