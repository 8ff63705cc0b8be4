"""Beyond the paper: how close OverProjNet gets to the limit of a set.

Rows the paper does not have, built from results the other modules produce:

- seeds: each Table 4 cell as mean ± std over seeds with a bootstrap interval
  (:mod:`overproj_pipeline.reporting.seed_stats`), and the CT-vs-no-CT difference paired over sets, architectures
  and seeds;
- the recipe: a seed ensemble (the mean prediction of every run the recipe's ``where`` selects per set, trained on
  the same labels as the paper's runs);
- the data-rich ceiling: the same architectures trained on every visible pose outside val/test;
- the classical baselines of :mod:`overproj_pipeline.fitting.baselines`: the geometry oracle and the fitted camera.

:func:`limit_table` puts them per set beside the paper's best architecture; :func:`limit_plot` draws it.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
import pandas as pd
from pydantic import Field

from overproj_pipeline.core.config import Float, Int, Mode, Seed, Strict, validate
from overproj_pipeline.reporting import seed_stats
from overproj_pipeline.reporting.figures import bgr_image, new_figure
from overproj_pipeline.reporting.tables import number, paper_key

PAPER_TABLE4 = "table4_main_both_dev_with_ct"


class Bootstrap(Strict):
    draws: Annotated[Int, Field(ge=100, le=100000)] = 2000
    seed: Seed = 0
    level: Annotated[Float, Field(gt=0.5, lt=1)] = 0.95


class Recipe(Strict):
    """An ensemble: the mean prediction of the runs ``where`` selects, per set."""

    name: str = "seed ensemble"
    where: dict[str, Any] = {"transform": True}


class Baselines(Strict):
    methods: list[str] = ["oracle", "fitted_camera"]
    modes: Annotated[list[Mode], Field(min_length=1)] = ["both_dev", "no_dev"]
    fit_seed: Seed = 0


class Beyond(Strict):
    mode: Mode = "both_dev"  # the deviation mode of the limit table (the paper's Table 4: both_dev)
    bootstrap: Bootstrap = Bootstrap()
    recipe: Recipe = Recipe(name="recipe")  # among the beyond_recipe runs (geometry-augmented training)
    ensemble: Recipe = Recipe()  # among the beyond_seeds runs (the paper's training data)
    baselines: Baselines = Baselines()
    data_rich_arch: str = "M"  # the architecture of the data-rich column of the limit table


def config(params: dict) -> Beyond:
    return validate(Beyond, params or {}, "beyond")


def select(results: pd.DataFrame, where: dict) -> pd.DataFrame:
    """The rows of ``results`` whose columns equal ``where``'s values (a list: any of them)."""
    keep = pd.Series(True, index=results.index)
    for key, value in where.items():
        if key not in results:
            raise KeyError(f"where names {key!r}, which is not a column of the results ({', '.join(results)})")
        keep &= results[key].isin(value if isinstance(value, list) else [value])
    return results[keep]


def recipe_results(predictions: pd.DataFrame, results: pd.DataFrame, recipe: Recipe) -> pd.DataFrame:
    """One row per set: the recipe's members and the acc / ME / MXE of their mean prediction."""
    chosen = select(results[results["status"] == "ok"], recipe.where)
    rows = []
    for set_name, part in chosen.groupby("set", sort=True):
        members = part["run_name"].tolist()
        width, height = int(part["width"].iloc[0]), int(part["height"].iloc[0])
        scores = seed_stats.ensemble_scores(predictions, members, width, height)
        rows.append(
            {
                "set": set_name,
                "mode": part["mode"].iloc[0],
                "method": recipe.name,
                "members": len(members),
                "archs": ",".join(dict.fromkeys(part["arch"])),
                "seeds": part["seed"].nunique(),
                **{f"test_{k}": v for k, v in scores.items()},
            }
        )
    return pd.DataFrame(rows)


def paper_best(paper_tables: dict, set_name: str) -> tuple[float, str]:
    """(accuracy, architecture) of the paper's best architecture on a set in Table 4 (NaN if it has none)."""
    cells = paper_tables.get(PAPER_TABLE4, {}).get(paper_key(set_name), {})
    if not cells:
        return float("nan"), ""
    arch = max(cells, key=lambda a: cells[a]["acc"])
    return float(cells[arch]["acc"]), arch


def _best(results: pd.DataFrame, set_name: str, where: dict) -> tuple[float, str]:
    part = select(results, {"set": set_name, **where})
    if part.empty or part["test_acc"].isna().all():
        return float("nan"), ""
    mean = part.groupby("arch")["test_acc"].mean()
    return float(mean.max()), str(mean.idxmax())


def limit_table(
    paper_tables: dict,
    seeds: pd.DataFrame,
    seed_summary: pd.DataFrame,
    recipe: pd.DataFrame,
    data_rich: pd.DataFrame,
    baselines: pd.DataFrame,
    cfg: Beyond,
    ensemble: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Per set: test accuracy of the paper's best architecture, ours (seed 0, best architecture, the paper's
    rule), ours over seeds (the best cell's mean ± std), the seed ensemble, the recipe, the data-rich ceiling, the
    fitted camera and the oracle, all on ``cfg.mode``."""
    sets = sorted(set(seeds["set"]) | set(baselines.get("set", [])))
    rows = []
    for set_name in sets:
        row: dict[str, Any] = {"set": set_name}
        row["paper_best"], row["paper_arch"] = paper_best(paper_tables, set_name)
        row["ours_seed0"], row["ours_arch"] = _best(seeds, set_name, {"mode": cfg.mode, "seed": 0, **cfg.recipe.where})
        cells = select(seed_summary, {"set": set_name})
        if not cells.empty:
            best = cells.loc[cells["acc_mean"].idxmax()]
            row.update(
                ours_mean=best["acc_mean"],
                ours_std=best["acc_std"],
                ours_lo=best["acc_lo"],
                ours_hi=best["acc_hi"],
                ours_mean_arch=best["arch"],
            )
        for col, frame in (("ensemble", ensemble), ("recipe", recipe)):
            r = select(frame, {"set": set_name}) if frame is not None and len(frame) else []
            row[col] = float(r["test_acc"].iloc[0]) if len(r) else float("nan")
        d = select(data_rich, {"set": set_name, "mode": cfg.mode, "arch": cfg.data_rich_arch})
        row["data_rich"] = float(d["test_acc"].mean()) if not d.empty else float("nan")
        row["data_rich_best"], row["data_rich_arch"] = _best(data_rich, set_name, {"mode": cfg.mode})
        for method in ("fitted_camera", "oracle"):
            b = select(baselines, {"set": set_name, "mode": cfg.mode, "method": method}) if len(baselines) else []
            row[method] = float(b["test_acc"].iloc[0]) if len(b) else float("nan")
        row["gap_closed"] = gap_closed(row["recipe"], row["paper_best"], row["oracle"])
        rows.append(row)
    return pd.DataFrame(rows)


def gap_closed(recipe: float, paper_best: float, oracle: float) -> float:
    """The share of the gap from the paper's best to the oracle that the recipe closes (NaN without a gap)."""
    gap = oracle - paper_best
    return (recipe - paper_best) / gap if gap > 0 else float("nan")


def _f(value, decimals: int = 3) -> str:
    return "–" if value is None or value != value else number(value, decimals)


def limit_markdown(table: pd.DataFrame, recipe_name: str, data_rich_arch: str, ensemble_name: str = "") -> str:
    lines = [
        "| set | paper best | ours, seed 0 (best arch) | ours, seed mean ± std [95 % CI] | seed ensemble | "
        f"recipe | data-rich {data_rich_arch} (best) | fitted camera | oracle | gap closed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table.to_dict("records"):
        seeds = (
            (
                f"{_f(r.get('ours_mean'))} ± {_f(r.get('ours_std'))} [{_f(r.get('ours_lo'))}, "
                f"{_f(r.get('ours_hi'))}] ({r.get('ours_mean_arch', '')})"
            )
            if "ours_mean" in r
            else "–"
        )
        lines.append(
            f"| {r['set']} | {_f(r['paper_best'])} ({r['paper_arch']}) | {_f(r['ours_seed0'])} "
            f"({r['ours_arch']}) | {seeds} | {_f(r.get('ensemble'))} | {_f(r['recipe'])} | "
            f"{_f(r['data_rich'])} ({_f(r['data_rich_best'])} {r['data_rich_arch']}) | "
            f"{_f(r['fitted_camera'])} | {_f(r['oracle'])} | {_f(r['gap_closed'], 2)} |"
        )
    return (
        f"### Table 4 beyond the paper: test accuracy per set\n\nSeed ensemble: {ensemble_name}. Recipe: "
        f"{recipe_name}. Gap closed: (recipe − "
        "paper best) / (oracle − paper best). The oracle is a reference, not a strict bound: it fits the pose to "
        "the noisy box by least squares, and a model of E[target | box] can beat that on average.\n\n"
        + "\n".join(lines)
    )


def seeds_markdown(summary: pd.DataFrame, paper_tables: dict) -> str:
    """Table 4 (both_dev, with CT) as mean ± std over seeds with the bootstrap interval, beside the paper."""
    archs = list(dict.fromkeys(summary["arch"]))
    lines = ["| set | " + " | ".join(archs) + " |", "|---" * (len(archs) + 1) + "|"]
    paper = paper_tables.get(PAPER_TABLE4, {})
    for set_name, part in summary.groupby("set", sort=True):
        cells = part.set_index("arch")
        row = []
        for arch in archs:
            if arch not in cells.index:
                row.append("–")
                continue
            c = cells.loc[arch]
            ref = paper.get(paper_key(set_name), {}).get(arch, {}).get("acc")
            row.append(
                f"{_f(c['acc_mean'])} ± {_f(c['acc_std'])} [{_f(c['acc_lo'])}, {_f(c['acc_hi'])}]"
                + (f" ({_f(ref)})" if ref is not None else "")
            )
        lines.append(f"| {set_name} | " + " | ".join(row) + " |")
    seeds = int(summary["seeds"].min()) if len(summary) else 0
    return (
        f"### Table 4 over seeds: test accuracy, mean ± std over {seeds} seeds [bootstrap 95 % interval of the "
        "mean] (paper)\n\nThe interval resamples the test samples and the seeds.\n\n" + "\n".join(lines)
    )


def ct_frame(ct: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """The paired CT differences of :func:`seed_stats.paired_difference` per grouping, in one long frame."""
    parts = []
    for by, frame in ct.items():
        group = frame[by].astype(str) if by in frame else "all"
        parts.append(frame.assign(by=by, group=group).drop(columns=[by], errors="ignore"))
    return pd.concat(parts, ignore_index=True)[
        ["by", "group", "pairs", "diff_mean", "diff_lo", "diff_hi", "share_better"]
    ]


def ct_markdown(ct: dict[str, pd.DataFrame]) -> str:
    frame = ct_frame(ct)
    lines = [
        "| pairs of | group | pairs | CT − no CT (accuracy) | 95 % interval | share where CT wins |",
        "|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        lines.append(
            f"| {r['by']} | {r['group']} | {r['pairs']} | {number(r['diff_mean'], 3, sign=True)} | "
            f"[{number(r['diff_lo'], 3, sign=True)}, {number(r['diff_hi'], 3, sign=True)}] | "
            f"{number(r['share_better'], 2)} |"
        )
    return (
        "### The coordinate transform, paired over sets, architectures and seeds\n\nEach pair: two runs that "
        "differ only in CT. The interval resamples test samples (per set) and pairs (a readable form of the "
        "paper's Figs. 12-15).\n\n" + "\n".join(lines)
    )


def recipe_markdown(recipe: pd.DataFrame, seeds: pd.DataFrame, name: str) -> str:
    """The recipe per set: each seed's mean ± std [interval] and the ensemble of all of them."""
    lines = [
        "| set | arch | runs | single run: mean ± std [95 % CI] | ensemble acc | ensemble ME (px) |",
        "|---|---|---|---|---|---|",
    ]
    by_set = seeds.groupby("set")
    for r in recipe.to_dict("records"):
        cells = by_set.get_group(r["set"]) if r["set"] in by_set.groups else seeds.iloc[0:0]
        single = (
            "; ".join(
                f"{c['arch']} {_f(c['acc_mean'])} ± {_f(c['acc_std'])} [{_f(c['acc_lo'])}, {_f(c['acc_hi'])}]"
                for c in cells.to_dict("records")
            )
            or "–"
        )
        lines.append(
            f"| {r['set']} | {r['archs']} | {r['members']} | {single} | {_f(r['test_acc'])} | {_f(r['test_ME'], 2)} |"
        )
    return f"### The recipe: {name}\n\n" + "\n".join(lines)


def baselines_markdown(results: pd.DataFrame) -> str:
    lines = ["| set | mode | method | acc | ME (px) | MXE (px) |", "|---|---|---|---|---|---|"]
    for r in results.sort_values(["set", "mode", "method"]).to_dict("records"):
        lines.append(
            f"| {r['set']} | {r['mode']} | {r['method']} | {_f(r['test_acc'])} | {_f(r['test_ME'], 2)} | "
            f"{_f(r['test_MXE'], 2)} |"
        )
    return (
        "### Classical baselines: geometry oracle and fitted camera\n\nOracle: the true camera and object size, "
        "the pose fitted to the box by least squares. Fitted camera: camera (HFOV, pose, k1) and object size "
        "fitted to the training pairs only, then the oracle's method.\n\n" + "\n".join(lines)
    )


def data_rich_frame(data_rich: pd.DataFrame, seeds: pd.DataFrame) -> pd.DataFrame:
    """Per set and architecture: test accuracy trained on every visible pose vs on the paper's labels (seed 0)."""
    rich = data_rich.groupby(["set", "mode", "arch"], as_index=False).agg(
        data_rich_acc=("test_acc", "mean"),
        data_rich_ME=("test_ME", "mean"),
        n_train=("n_train", "max"),
        epochs=("epochs", "max"),
    )
    base = (
        select(seeds, {"seed": 0, "transform": True})
        .groupby(["set", "mode", "arch"], as_index=False)
        .agg(paper_labels_acc=("test_acc", "mean"), paper_labels_n_train=("n_train", "max"))
    )
    return rich.merge(base, on=["set", "mode", "arch"], how="left")


def data_rich_markdown(data_rich: pd.DataFrame, seeds: pd.DataFrame) -> str:
    frame = data_rich_frame(data_rich, seeds)
    lines = [
        "| set | arch | trained on | epochs | test acc | with the paper's labels (n) |",
        "|---|---|---|---|---|---|",
    ]
    for r in frame.to_dict("records"):
        lines.append(
            f"| {r['set']} | {r['arch']} | {int(r['n_train'])} | {int(r['epochs'])} | "
            f"{_f(r['data_rich_acc'])} | {_f(r['paper_labels_acc'])} "
            f"({_f(r['paper_labels_n_train'], 0)}) |"
        )
    return "### Data-rich ceiling: trained on every visible pose outside val/test\n\n" + "\n".join(lines)


COLUMNS = [
    ("paper_best", "paper best", "0.6"),
    ("ours_seed0", "ours (seed 0)", "tab:blue"),
    ("ensemble", "seed ensemble", "tab:cyan"),
    ("recipe", "recipe", "tab:green"),
    ("data_rich", "data-rich ceiling", "tab:red"),
    ("fitted_camera", "fitted camera", "tab:purple"),
    ("oracle", "oracle", "0.15"),
]


def limit_plot(
    table: pd.DataFrame, title: str = "How close is OverProjNet to the limit? (test accuracy)", dpi: int = 110
) -> np.ndarray:
    """A grouped bar chart (BGR uint8 image) of :func:`limit_table`'s columns per set."""
    fig, canvas = new_figure((9, 4.4), dpi)
    ax = fig.add_subplot()
    n, width = len(COLUMNS), 0.8 / len(COLUMNS)
    x = np.arange(len(table))
    for i, (col, label, color) in enumerate(COLUMNS):
        values = table[col].to_numpy(dtype=float) if col in table else np.full(len(table), np.nan)
        ax.bar(x + (i - (n - 1) / 2) * width, np.nan_to_num(values), width, label=label, color=color)
    ax.set_xticks(x, table["set"])
    ax.set_ylim(0.4, 1.0)
    ax.set_ylabel("test accuracy (error <= 0.5 % of the diagonal)")
    ax.set_title(title, fontsize=10)
    ax.legend(ncol=3, fontsize=8, loc="lower left")
    ax.grid(axis="y", alpha=0.3)
    return bgr_image(fig, canvas)
