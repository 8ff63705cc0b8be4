"""The paper's conclusions of Tables 7-11 as checks that run on any results table: ours, or the paper's own
values turned into one (:func:`paper_results`), so both verdicts come from the same rule.

A check compares mean test accuracies (over seeds) within each (set, transform) and counts where the claim holds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from overproj_pipeline.reporting.tables import number, our_set

DEPTH = ["linear", "XS", "S", "M", "L", "XL"]  # by number of hidden layers
FAR_WORSE = 0.10  # "far worse": at least this much lower test accuracy


@dataclass
class Verdict:
    """How often a claim holds: ``holds`` of ``of`` comparisons, with one line per comparison."""

    holds: int
    of: int
    details: list[str] = field(default_factory=list)

    def text(self) -> str:
        if self.of == 0:
            return "no runs to compare"
        word = "yes" if self.holds == self.of else "no" if self.holds == 0 else "partly"
        return f"{word} ({self.holds}/{self.of})"


def _acc(results: pd.DataFrame, by: list[str]) -> pd.Series:
    ok = results[results["status"] == "ok"] if "status" in results.columns else results
    return ok.groupby(by)["test_acc"].mean()


def _per_set_ct(results: pd.DataFrame, axis: str, compare) -> Verdict:
    """``compare({value: acc})`` -> (holds, detail) for each (set, transform) with all values of ``axis``."""
    if results.empty:
        return Verdict(0, 0)
    acc = _acc(results, ["set", "transform", axis])
    values = sorted(results[axis].unique())
    verdict = Verdict(0, 0)
    for (set_name, transform), group in acc.groupby(level=[0, 1]):
        by_value = {v: group.xs(v, level=2).iloc[0] for v in values if v in group.index.get_level_values(2)}
        if len(by_value) < len(values):
            continue
        holds, detail = compare(by_value)
        verdict.of += 1
        verdict.holds += bool(holds)
        verdict.details.append(f"{set_name} {'with' if transform else 'without'} CT: {detail}")
    return verdict


def mse_beats_mhoe(results: pd.DataFrame) -> Verdict:
    rows = results[results["loss"].isin(["mse", "mhoe"])]
    return _per_set_ct(rows, "loss", lambda a: (a["mse"] > a["mhoe"], f"MSE {a['mse']:.3f}, MHOE {a['mhoe']:.3f}"))


def bn_hurts(results: pd.DataFrame) -> Verdict:
    rows = results[results["dropout"] == 0]
    return _per_set_ct(rows, "batch_norm", lambda a: (a[False] > a[True], f"no BN {a[False]:.3f}, BN {a[True]:.3f}"))


def dropout_hurts_more_as_p_grows(results: pd.DataFrame) -> Verdict:
    """Accuracy never rises with p, and is lower at the largest p than without dropout."""
    rows = results[~results["batch_norm"].astype(bool)]

    def compare(acc: dict) -> tuple[bool, str]:
        ps = sorted(acc)
        series = [acc[p] for p in ps]
        holds = all(b <= a for a, b in zip(series, series[1:])) and series[-1] < series[0]
        return holds, ", ".join(f"p={p:g}: {acc[p]:.3f}" for p in ps)

    return _per_set_ct(rows, "dropout", compare)


def linear_far_worse(results: pd.DataFrame, margin: float = FAR_WORSE) -> Verdict:
    rows = results[results["arch"].isin(["linear", "M"])]
    return _per_set_ct(
        rows, "arch", lambda a: (a["M"] - a["linear"] >= margin, f"linear {a['linear']:.3f}, M {a['M']:.3f}")
    )


def ct_gain_by_arch(results: pd.DataFrame) -> pd.Series:
    """Mean test accuracy with CT minus without, per architecture (pairs equal in every other axis)."""
    keys = [c for c in ("set", "mode", "arch", "loss", "batch_norm", "dropout", "seed") if c in results.columns]
    acc = _acc(results, keys + ["transform"]).unstack("transform")
    if True not in acc.columns or False not in acc.columns:
        return pd.Series(dtype=float)
    gain = (acc[True] - acc[False]).dropna().groupby(level="arch").mean()
    return gain.reindex([a for a in DEPTH if a in gain.index])


def ct_helps_deeper_less(results: pd.DataFrame) -> Verdict:
    """The CT gain falls with depth: each deeper architecture gains no more than the shallowest (rank correlation
    of depth and gain below zero)."""
    gain = ct_gain_by_arch(results)
    if len(gain) < 2:
        return Verdict(0, 0)
    depth = np.arange(len(gain))
    rho = pd.Series(depth).corr(pd.Series(gain.to_numpy()).rank(), method="spearman")
    detail = (
        ", ".join(f"{a} {number(g, 3, sign=True)}" for a, g in gain.items())
        + f"; Spearman rho(depth, gain) = {number(rho, 2, sign=True)}"
    )
    return Verdict(int(rho < 0), 1, [detail])


CLAIMS = {  # table -> (claim, check, experiment whose results it reads)
    "table7": ("The transform helps deeper networks less", ct_helps_deeper_less, "ablation_coord_transform"),
    "table8": ("MSE beats MHOE", mse_beats_mhoe, "ablation_loss"),
    "table9": ("BatchNorm hurts", bn_hurts, "ablation_regularization"),
    "table10": ("Dropout hurts more as p grows", dropout_hurts_more_as_p_grows, "ablation_regularization"),
    "table11": (
        f"The linear perceptron is far worse than M (≥ {FAR_WORSE:.2f} lower accuracy)",
        linear_far_worse,
        "ablation_perceptron",
    ),
}


# --- the paper's values as results tables ------------------------------------------------------------------------

_CT = {"w_CT": True, "wo_CT": False}
PAPER_CT_TABLES = {  # mode -> (the paper's table with CT, its Table 7 part without CT)
    "both_dev": ("table4_main_both_dev_with_ct", "both_dev"),
    "proj_dev": ("table6a_no_bbox_dev_with_ct", "proj_dev_only (OSIG=0)"),
    "bbox_dev": ("table6b_no_proj_dev_with_ct", "bbox_dev_only (PSIG=0)"),
    "no_dev": ("table6c_no_dev_with_ct", "no_dev"),
}
_BASE = {"mode": "both_dev", "arch": "M", "loss": "mse", "batch_norm": False, "dropout": 0.0, "seed": 0}


def _row(paper_set: str, transform: bool, acc: float, **axes) -> dict:
    return {**_BASE, "set": our_set(paper_set), "transform": transform, **axes, "test_acc": acc, "status": "ok"}


def paper_results(paper_tables: dict) -> dict[str, pd.DataFrame]:
    """The paper's accuracies of Tables 4 and 6-11 as results frames, keyed like :data:`CLAIMS`."""
    t8 = [
        _row(s, _CT[ct], v["acc"], loss=name.lower())
        for s, cells in paper_tables["table8_loss_M_on_CRI"].items()
        for key, v in cells.items()
        for name, ct in [key.split("_", 1)]
    ]
    t9 = [
        _row(s, _CT[ct], v["acc"], batch_norm=bn == "with_bn")
        for bn, sets in paper_tables["table9_batchnorm_M_on_CRI"].items()
        for s, cells in sets.items()
        for ct, v in cells.items()
    ]
    t10 = [
        _row(s, _CT[ct], v["acc"], dropout=float(p))
        for p, sets in paper_tables["table10_dropout_M_on_CRI"].items()
        for s, cells in sets.items()
        for ct, v in cells.items()
    ]
    m_rows = [r for r in t8 if r["loss"] == "mse"]
    t11 = [
        _row(s, _CT[ct], v["acc"], arch="linear")
        for s, cells in paper_tables["table11_linear_perceptron_on_CRI"].items()
        for ct, v in cells.items()
    ]
    t7 = []
    for mode, (key, plain) in PAPER_CT_TABLES.items():
        for transform, table in ((True, paper_tables[key]), (False, paper_tables["table7_without_ct"][plain])):
            t7 += [
                _row(s, transform, v["acc"], mode=mode, arch=arch)
                for s, archs in table.items()
                if s.startswith("OSI/")
                for arch, v in archs.items()
            ]
    return {
        "table7": pd.DataFrame(t7),
        "table8": pd.DataFrame(t8),
        "table9": pd.DataFrame(t9),
        "table10": pd.DataFrame(t10),
        "table11": pd.DataFrame(t11 + m_rows),
    }
