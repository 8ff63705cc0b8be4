"""Tables 1-3: the simulated sets, the annotation sets and the optimiser presets, beside the paper's."""

from __future__ import annotations

import numpy as np
import pandas as pd

from overproj_pipeline.reporting import profiles
from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import CRI_SETS, NOT_PUBLIC, markdown
from overproj_pipeline.tracking import store as mlflow_store


def beside(ours, paper) -> str:
    """``ours`` alone when it equals the paper's value, else ``ours (paper)``."""

    def fmt(v):
        return f"{0.0 if v == 0 else v:g}" if isinstance(v, float) else str(v)  # never "-0"

    if paper is None or (isinstance(paper, float) and paper != paper):
        return fmt(ours)
    return fmt(ours) if np.isclose(float(ours), float(paper)) else f"{fmt(ours)} ({fmt(paper)})"


def table1(
    summaries: dict[str, dict],
    paper_tables: dict,
    sets: list[str],
    source: str = "",
    command: str = "kedro run --pipelines=simulate",
) -> tuple[pd.DataFrame, str]:
    """Table 1: each simulated set's camera, object, grid and sigma, and its pose counts, beside the paper's
    (``source``: whose ``simulate`` runs, in the title; ``command``: the one that simulates a missing set)."""
    spec = paper_tables["table1_simulation_sets"]
    rows, lines = [], []
    for name in sets:
        if name not in summaries:
            lines.append(f"| {name} | not in MLflow: run `{command}` |" + " |" * 9)
            continue
        cfg, poses = summaries[name]["config"], summaries[name]["poses"]
        paper = dict(zip(spec["columns"], spec[name])) if name in spec else {}
        cam, obj, grid, sigma = cfg["camera"], cfg["object"], cfg["grid"], cfg["sigma"]
        counts = poses.get("both_dev", next(iter(poses.values())))
        row = {
            "set": name,
            "hfov_deg": cam["hfov_deg"],
            "k1": cam["k1"],
            "k2": cam["k2"],
            "width": cam["width"],
            "height": cam["height"],
            "cam_x": cam["position"][0],
            "cam_y": cam["position"][1],
            "cam_z": cam["position"][2],
            "roll_deg": cam["roll_deg"],
            "pitch_deg": cam["pitch_deg"],
            "yaw_deg": cam["yaw_deg"],
            "obj_w": obj["width"],
            "obj_h": obj["height"],
            "obj_l": obj["length"],
            "x_min": grid["x"]["min"],
            "x_max": grid["x"]["max"],
            "y_min": -grid["height"]["max"],
            "y_max": -grid["height"]["min"],
            "z_min": grid["z"]["min"],
            "z_max": grid["z"]["max"],
            "rot_min_deg": grid["rot_deg"]["min"],
            "rot_max_deg": grid["rot_deg"]["max"],
            "bbox_sigma": sigma["bbox"],
            "proj_sigma": sigma["proj"],
            "visible": counts["visible"],
            "n_train": counts.get("train", 0),
            "n_val": counts.get("val", 0),
            "n_test": counts.get("test", 0),
        }
        rows.append({**row, **{f"paper_{k}": paper.get(k, np.nan) for k in row if k in paper}})
        b = {k: beside(row[k], paper.get(k)) for k in row if k != "set"}
        lines.append(
            " | ".join(
                [
                    f"| {name}",
                    f"{b['hfov_deg']}°, k1 {b['k1']}, k2 {b['k2']}, {b['width']}×{b['height']}",
                    f"({b['cam_x']}, {b['cam_y']}, {b['cam_z']}), roll {b['roll_deg']}, pitch {b['pitch_deg']}, "
                    f"yaw {b['yaw_deg']}",
                    f"{b['obj_w']} × {b['obj_h']} × {b['obj_l']}",
                    f"x [{b['x_min']}, {b['x_max']}], y [{b['y_min']}, {b['y_max']}], z [{b['z_min']}, {b['z_max']}], "
                    f"rot [{b['rot_min_deg']}, {b['rot_max_deg']}]°",
                    f"{b['bbox_sigma']} / {b['proj_sigma']}",
                    f"{row['visible']}",
                    b["n_train"],
                    b["n_val"],
                    f"{b['n_test']} |",
                ]
            )
        )
    head = (
        "| set | camera (HFOV, distortion, image) | position (m), angles (°) | object w × h × l (m) | "
        "grid (m) | σ bbox / proj (px) | visible poses | train | val | test |\n|" + "---|" * 10
    )
    title = "## Table 1: simulated sets (OverheadSimIntenseye" + (f"; {source}" if source else "") + ")"
    text = (
        f"{title}\n\nFrom the sets' `simulate` runs in MLflow. Cells: "
        "ours, with the paper's value in brackets where it differs. y is up-negative as in the paper (our grid "
        "gives heights). Counts are of the both_dev mode (every mode shares the poses).\n\n"
        + head
        + "\n"
        + "\n".join(lines)
        + "\n"
    )
    return pd.DataFrame(rows), text


def table2(
    results: dict[str, pd.DataFrame], annotation_sets: list[str], paper_tables: dict, source: str = ""
) -> tuple[pd.DataFrame, str]:
    """Table 2: the annotation sets present (public JSON format) with their sizes, beside the paper's CRI sets."""
    found = [r for r in results.values() if not r.empty]
    runs = pd.concat(found, ignore_index=True) if found else pd.DataFrame()
    paper = paper_tables["table2_crane_sets"]
    rows = []
    for name in list(annotation_sets) + [s for s in CRI_SETS if s not in annotation_sets]:
        ref = paper.get(CRI_SETS.get(name, "").split("/")[-1], {})
        seen = runs[runs["set"] == name] if not runs.empty else runs
        if seen.empty:
            why = NOT_PUBLIC if name not in annotation_sets else "no runs in MLflow"
            sizes = {k: np.nan for k in ("width", "height", "n_train", "n_val", "n_test")}
            rows.append({"set": name, "status": why, **sizes, **{f"paper_{k}": v for k, v in ref.items()}})
            continue
        first = seen.iloc[0]
        rows.append(
            {
                "set": name,
                "status": "present",
                "width": first.get("width"),
                "height": first.get("height"),
                **{k: first[k] for k in ("n_train", "n_val", "n_test")},
                **{f"paper_{k}": v for k, v in ref.items()},
            }
        )
    frame = pd.DataFrame(rows)
    shown = []
    for r in rows:
        ref = {k[6:]: v for k, v in r.items() if k.startswith("paper_")}
        if r["status"] != "present":
            ours = [r["status"]] * 4
        else:
            ours = [f"{int(r['width'])}×{int(r['height'])}", *(str(int(r[k])) for k in ("n_train", "n_val", "n_test"))]
        counts = [str(ref[k]) for k in ("n_train", "n_val", "n_test")] if ref else []
        paper_cells = [f"{ref['width_px']}×{ref['height_px']}", *counts] if ref else ["—"] * 4
        shown.append(
            {
                "set": r["set"],
                **{c: f"{o} ({p})" for c, o, p in zip(("image", "train", "val", "test"), ours, paper_cells)},
            }
        )
    title = "## Table 2: annotation sets (public JSON format" + (f"; {source}" if source else "") + ")"
    text = (
        f"{title}\n\nThe sets listed in `annotation_sets`, sizes from "
        "their runs in MLflow; cells: ours (paper). CraneIntenseye is not public: without its files its rows "
        f'read "{NOT_PUBLIC}".\n\n' + markdown(pd.DataFrame(shown)) + "\n"
    )
    return frame, text


def table3(hyperparameters: dict, paper_tables: dict, source: str = "") -> tuple[pd.DataFrame, str]:
    """Table 3: the optimiser presets in use beside the paper's (``source``: whose presets, in the title)."""
    paper = paper_tables["table3_hyperparameters"]
    rows = []
    for arch, hp in hyperparameters.items():
        ref = paper.get(arch, {})
        rows.append(
            {
                "preset": arch,
                "batch_size": beside(hp["batch_size"], ref.get("batch_size")),
                "lr": beside(hp["lr"], ref.get("lr")),
                "scheduler": hp["scheduler"]
                + (f" ({ref['scheduler']})" if ref and ref["scheduler"] != hp["scheduler"] else ""),
                "eps": beside(hp["eps"], ref.get("adamw_eps")),
                "weight_decay": beside(hp["weight_decay"], ref.get("weight_decay")),
            }
        )
    frame = pd.DataFrame(rows)
    title = "## Table 3: optimiser presets (AdamW" + (f"; {source}" if source else "") + ")"
    text = (
        f"{title}\n\nOurs (paper, where it differs). `one_cycle_momentum` is the "
        "paper's one-cycle with AdamW's β1 cycled as its reference trainer ran it; `linear` and `M/mhoe` come "
        "from the paper's text.\n\n" + markdown(frame) + "\n"
    )
    return frame, text


def build(ctx: Context) -> Section:
    """Tables 1-3: Table 1 from the ``simulate`` runs, Table 2 from the experiments' runs, Table 3 from this report's
    presets."""
    simulate, annotation_sets, profile = ctx.parameters["simulate"], ctx.annotation_sets, ctx.profile
    sim_sets = [s for s in simulate["sets"] if s not in annotation_sets]
    summaries = mlflow_store.set_summaries(ctx.experiment_id, sim_sets)
    sim_profiles = sorted({mlflow_store.run_profile(s.get("run_id")) for s in summaries.values()})
    t1, t1_md = table1(
        summaries,
        ctx.paper_tables,
        sim_sets,
        f"`simulate` runs of the {', '.join(sim_profiles)} profile" if sim_profiles else "",
        f"kedro run --pipelines=simulate{profiles.env_option(profile)}",
    )
    labels = ctx.labels
    t2, t2_md = table2(
        ctx.results,
        annotation_sets,
        ctx.paper_tables,
        f"sizes from the runs of: {'; '.join(sorted(set(labels.values())))}" if labels else "",
    )
    t3, t3_md = table3(ctx.parameters["hyperparameters"], ctx.paper_tables, f"this report's {profile} profile")
    return Section({"table1": t1, "table2": t2, "table3": t3}, {}, "\n".join([t1_md, t2_md, t3_md]))
