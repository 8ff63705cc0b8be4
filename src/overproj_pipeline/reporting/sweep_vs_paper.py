"""``sweep_vs_paper``: the sweep's best hyperparameters against the paper's presets, trained on the same sets and
seeds. Per study (architecture, and loss where it is not MSE) and set: each side's mean and std of the test accuracy
over the seeds, and the paired difference (sweep − paper, seed by seed) with its 95 % t interval; a last row per
study averages the sets seed by seed. The goals: on the swept set the sweep's mean is at least the preset's − 0.005,
and over all sets at least the preset's."""

from __future__ import annotations

import numpy as np
import pandas as pd

ALL_SETS = "all sets"
SET01_MARGIN = 0.005  # the swept set: the sweep may be this much below the preset and still meet the goal
COLUMNS = [
    "arch",
    "set",
    "preset_mean",
    "preset_std",
    "sweep_mean",
    "sweep_std",
    "diff",
    "diff_low",
    "diff_high",
    "n_seeds",
    "goal",
    "met",
]


def study_key(arch: str, loss: str) -> str:
    return arch if loss == "mse" else f"{arch}/{loss}"


def _row(study: str, set_name: str, paper: pd.Series, sweep: pd.Series, goal: float | None) -> dict:
    """One line from the two sides' accuracies indexed by seed (only seeds both sides have are paired)."""
    seeds = sorted(set(paper.index) & set(sweep.index))
    a, b = paper.loc[seeds].to_numpy(float), sweep.loc[seeds].to_numpy(float)
    d = b - a
    n = len(d)
    from scipy import stats  # here: scipy.stats takes seconds to import

    half = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n) if n > 1 else np.nan
    diff = d.mean() if n else np.nan
    return {
        "arch": study,
        "set": set_name,
        "preset_mean": a.mean() if n else np.nan,
        "preset_std": a.std(ddof=1) if n > 1 else np.nan,
        "sweep_mean": b.mean() if n else np.nan,
        "sweep_std": b.std(ddof=1) if n > 1 else np.nan,
        "diff": diff,
        "diff_low": diff - half,
        "diff_high": diff + half,
        "n_seeds": n,
        "goal": goal,
        "met": bool(diff >= goal) if goal is not None and n else None,
    }


def paired_table(results: pd.DataFrame, swept_set: str = "Set01") -> pd.DataFrame:
    """The table from an experiment's results with a ``hyperparameters`` column (``paper`` / ``sweep``)."""
    if "hyperparameters" not in results.columns:
        raise ValueError("sweep_vs_paper needs results with a hyperparameters column (an experiment with presets)")
    ok = results[results["status"] == "ok"].assign(study=lambda f: [study_key(a, lo) for a, lo in zip(f.arch, f.loss)])
    acc = ok.pivot_table(index=["study", "set", "seed"], columns="hyperparameters", values="test_acc", aggfunc="first")
    lines = []
    for study in dict.fromkeys(ok["study"]):
        part = acc.loc[study]
        sets = list(dict.fromkeys(ok.loc[ok["study"] == study, "set"]))
        for set_name in sets:
            cell = part.loc[set_name]
            goal = -SET01_MARGIN if set_name == swept_set else None
            lines.append(
                _row(
                    study,
                    set_name,
                    cell.get("paper", pd.Series(dtype=float)),
                    cell.get("sweep", pd.Series(dtype=float)),
                    goal,
                )
            )
        if len(sets) > 1:  # the mean over the sets, seed by seed (seeds that have every set on both sides)
            wide = part.unstack("set")
            full = wide.dropna()
            lines.append(_row(study, ALL_SETS, full["paper"].mean(axis=1), full["sweep"].mean(axis=1), 0.0))
    return pd.DataFrame(lines, columns=COLUMNS)


def _pm(mean: float, std: float) -> str:
    return "–" if mean != mean else f"{mean:.3f}" + (f" ± {std:.3f}" if std == std else "")


def markdown(table: pd.DataFrame, title: str) -> str:
    """The table as Markdown, with each goal and whether it is met."""
    rows = []
    for r in table.to_dict("records"):
        interval = "–" if r["diff_low"] != r["diff_low"] else f"[{r['diff_low']:+.3f}, {r['diff_high']:+.3f}]"
        goal = (
            ""
            if r["goal"] is None or r["goal"] != r["goal"]
            else f"≥ {r['goal']:+.3f}: {'met' if r['met'] else 'missed'}"
        )
        rows.append(
            {
                "study": r["arch"],
                "set": r["set"],
                "paper preset": _pm(r["preset_mean"], r["preset_std"]),
                "sweep": _pm(r["sweep_mean"], r["sweep_std"]),
                "sweep − paper": "–" if r["diff"] != r["diff"] else f"{r['diff']:+.3f}",
                "95 % interval": interval,
                "seeds": int(r["n_seeds"]),
                "goal": goal,
            }
        )
    missed = [f"{r['arch']} {r['set']}" for r in table.to_dict("records") if r["met"] is False]
    verdict = "Every goal is met." if not missed else "Goals missed: " + ", ".join(missed) + "."
    return (
        f"## {title}\n\nTest accuracy over the seeds (mean ± std); sweep − paper is paired seed by seed, with its "
        f"95 % t interval. Goals: on the swept set sweep − paper ≥ −{SET01_MARGIN}; over all sets ≥ 0. {verdict}\n\n"
        + pd.DataFrame(rows).to_markdown(index=False, disable_numparse=True)
        + "\n"
    )
