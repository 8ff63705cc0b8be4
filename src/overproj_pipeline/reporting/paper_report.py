"""The report: every table and figure of the experiments, rebuilt from the MLflow store, beside the paper.

:func:`build_report` reads each experiment's runs back from MLflow (:mod:`overproj_pipeline.tracking.store`), lays
them out with the experiment's own table and figure layouts, and adds Tables 1-3 (data and presets), the paper's
conclusions of Tables 7-11 checked on our runs, and the qualitative frames logged by ``qualitative``.
"""

from __future__ import annotations

import logging
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from overproj_pipeline.reporting import conclusions
from overproj_pipeline.tools import fidelity_results
from overproj_pipeline.tracking import store as mlflow_store
from overproj_pipeline.reporting import tables as report
from overproj_pipeline.core.experiment import AXIS_NAMES, PARAM_FIELDS, run_specs, validate_experiment
from overproj_pipeline.pipelines.experiment import nodes as experiment_nodes

log = logging.getLogger(__name__)

CRI_SETS = {"CRI_Set01": "CRI/Set01", "CRI_Set02": "CRI/Set02"}
NOT_PUBLIC = "CRI only"  # a paper value on CraneIntenseye, whose files are not here


def _md(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True)


def _beside(ours, paper) -> str:
    """``ours`` alone when it equals the paper's value, else ``ours (paper)``."""
    def fmt(v):
        return f"{v:g}" if isinstance(v, float) else str(v)
    if paper is None or (isinstance(paper, float) and paper != paper):
        return fmt(ours)
    return fmt(ours) if np.isclose(float(ours), float(paper)) else f"{fmt(ours)} ({fmt(paper)})"


def table1(summaries: dict[str, dict], paper_tables: dict, sets: list[str]) -> tuple[pd.DataFrame, str]:
    """Table 1: each simulated set's camera, object, grid and sigma, and its pose counts, beside the paper's."""
    spec = paper_tables["table1_simulation_sets"]
    rows, lines = [], []
    for name in sets:
        if name not in summaries:
            lines.append(f"| {name} | not in MLflow: run `kedro run --pipelines=simulate` |" + " |" * 9)
            continue
        cfg, poses = summaries[name]["config"], summaries[name]["poses"]
        paper = dict(zip(spec["columns"], spec[name])) if name in spec else {}
        cam, obj, grid, sigma = cfg["camera"], cfg["object"], cfg["grid"], cfg["sigma"]
        counts = poses.get("both_dev", next(iter(poses.values())))
        row = {"set": name, "hfov_deg": cam["hfov_deg"], "k1": cam["k1"], "k2": cam["k2"],
               "width": cam["width"], "height": cam["height"], "cam_x": cam["position"][0],
               "cam_y": cam["position"][1], "cam_z": cam["position"][2], "roll_deg": cam["roll_deg"],
               "pitch_deg": cam["pitch_deg"], "yaw_deg": cam["yaw_deg"], "obj_w": obj["width"], "obj_h": obj["height"],
               "obj_l": obj["length"], "x_min": grid["x"]["min"], "x_max": grid["x"]["max"],
               "y_min": -grid["height"]["max"], "y_max": -grid["height"]["min"], "z_min": grid["z"]["min"],
               "z_max": grid["z"]["max"], "rot_min_deg": grid["rot_deg"]["min"], "rot_max_deg": grid["rot_deg"]["max"],
               "bbox_sigma": sigma["bbox"], "proj_sigma": sigma["proj"], "visible": counts["visible"],
               "n_train": counts.get("train", 0), "n_val": counts.get("val", 0), "n_test": counts.get("test", 0)}
        rows.append({**row, **{f"paper_{k}": paper.get(k, np.nan) for k in row if k in paper}})
        b = {k: _beside(row[k], paper.get(k)) for k in row if k != "set"}
        lines.append(" | ".join([
            f"| {name}", f"{b['hfov_deg']}°, k1 {b['k1']}, k2 {b['k2']}, {b['width']}×{b['height']}",
            f"({b['cam_x']}, {b['cam_y']}, {b['cam_z']}), roll {b['roll_deg']}, pitch {b['pitch_deg']}, "
            f"yaw {b['yaw_deg']}", f"{b['obj_w']} × {b['obj_h']} × {b['obj_l']}",
            f"x [{b['x_min']}, {b['x_max']}], y [{b['y_min']}, {b['y_max']}], z [{b['z_min']}, {b['z_max']}], "
            f"rot [{b['rot_min_deg']}, {b['rot_max_deg']}]°", f"{b['bbox_sigma']} / {b['proj_sigma']}",
            f"{row['visible']}", b["n_train"], b["n_val"], f"{b['n_test']} |"]))
    head = ("| set | camera (HFOV, distortion, image) | position (m), angles (°) | object w × h × l (m) | "
            "grid (m) | σ bbox / proj (px) | visible poses | train | val | test |\n|" + "---|" * 10)
    text = ("## Table 1: simulated sets (OverheadSimIntenseye)\n\nFrom the sets' `simulate` runs in MLflow. Cells: "
            "ours, with the paper's value in brackets where it differs. y is up-negative as in the paper (our grid "
            "gives heights). Counts are of the both_dev mode (every mode shares the poses).\n\n"
            + head + "\n" + "\n".join(lines) + "\n")
    return pd.DataFrame(rows), text


def table2(results: dict[str, pd.DataFrame], annotation_sets: list[str],
           paper_tables: dict) -> tuple[pd.DataFrame, str]:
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
        rows.append({"set": name, "status": "present", "width": first.get("width"), "height": first.get("height"),
                     **{k: first[k] for k in ("n_train", "n_val", "n_test")},
                     **{f"paper_{k}": v for k, v in ref.items()}})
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
        shown.append({"set": r["set"], **{c: f"{o} ({p})" for c, o, p in zip(("image", "train", "val", "test"), ours,
                                                                               paper_cells)}})
    text = ("## Table 2: annotation sets (public JSON format)\n\nThe sets listed in `annotation_sets`, sizes from "
            "their runs in MLflow; cells: ours (paper). CraneIntenseye is not public: without its files its rows "
            f"read \"{NOT_PUBLIC}\".\n\n" + _md(pd.DataFrame(shown)) + "\n")
    return frame, text


def table3(hyperparameters: dict, paper_tables: dict) -> tuple[pd.DataFrame, str]:
    """Table 3: the optimiser presets in use beside the paper's."""
    paper = paper_tables["table3_hyperparameters"]
    rows = []
    for arch, hp in hyperparameters.items():
        ref = paper.get(arch, {})
        rows.append({"preset": arch, "batch_size": _beside(hp["batch_size"], ref.get("batch_size")),
                     "lr": _beside(hp["lr"], ref.get("lr")), "scheduler": hp["scheduler"] + (
                         f" ({ref['scheduler']})" if ref and ref["scheduler"] != hp["scheduler"] else ""),
                     "eps": _beside(hp["eps"], ref.get("adamw_eps")),
                     "weight_decay": _beside(hp["weight_decay"], ref.get("weight_decay"))})
    frame = pd.DataFrame(rows)
    text = ("## Table 3: optimiser presets (AdamW)\n\nOurs (paper, where it differs). `one_cycle_momentum` is the "
            "paper's one-cycle with AdamW's β1 cycled as its reference trainer ran it; `linear` and `M/mhoe` come "
            "from the paper's text.\n\n" + _md(frame) + "\n")
    return frame, text


def _missing_sets(annotation_sets: list[str]) -> dict[str, str]:
    return {s: NOT_PUBLIC if s not in annotation_sets else "not run" for s in CRI_SETS}


def experiment_section(name: str, experiment: dict, results: pd.DataFrame, missing: pd.DataFrame, paper_tables: dict,
                       annotation_sets: list[str]) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of one experiment from its results rebuilt from MLflow."""
    exp = validate_experiment(name, experiment)
    total = len(results) + len(missing)
    parts = [f"# `{name}`", "", f"{len(results)} of {total} runs of the grid found in MLflow "
             f"(`tags.experiment = '{name}'`)."]
    if not missing.empty:
        parts.append(f"Missing (not trained, or not evaluated yet): {', '.join(missing['run_name'][:20])}"
                     + (" ..." if len(missing) > 20 else "") + f"; run `kedro run --pipelines={name}`.")
    tables, images = {}, {}
    if results.empty:
        return tables, images, "\n".join(parts) + "\n"
    for table, layout in exp.tables.items():
        try:
            frame, text = experiment_nodes.make_table(results, paper_tables, layout.model_dump(), f"{name}.{table}",
                                                      _missing_sets(annotation_sets))
        except report.NoMatchingRuns as err:
            parts += ["", f"{table}: {err}"]
            continue
        tables[f"{name}.{table}"] = frame
        parts += ["", text]
    for figure, layout in exp.figures.items():
        key = f"{name}.{figure}"
        try:
            images[key] = experiment_nodes.make_figure(results, layout.model_dump(), key)
        except ValueError as err:  # no runs, or no pairs with and without CT
            parts += ["", f"{figure}: not drawn ({err})"]
            continue
        parts += ["", f"## {layout.title}", "", f"![{layout.title}](report/figures/{key}.png)"]
    return tables, images, "\n".join(parts) + "\n"


def conclusions_section(results: dict[str, pd.DataFrame], paper_tables: dict) -> tuple[pd.DataFrame, str]:
    """Each of the paper's conclusions (Tables 7-11): the paper's verdict (from its values) beside ours."""
    paper = conclusions.paper_results(paper_tables)
    rows = []
    for table, (claim, check, experiment) in conclusions.CLAIMS.items():
        theirs = check(paper[table])
        ours_runs = results.get(experiment)
        ours = check(ours_runs) if ours_runs is not None and not ours_runs.empty else conclusions.Verdict(0, 0)
        source = "OSI" if table == "table7" else "CRI"
        rows.append({"table": table, "claim": claim, "paper": f"{theirs.text()} ({source})",
                     "ours": f"{ours.text()} ({experiment})", "ours_details": "; ".join(ours.details),
                     "paper_details": "; ".join(theirs.details)})
    frame = pd.DataFrame(rows)
    shown = frame[["table", "claim", "paper", "ours"]]
    details = "\n".join(f"- **{r['table']}**, ours: {r['ours_details'] or 'no runs'}" for r in rows)
    text = ("# Conclusions of the paper, checked\n\nEach claim is checked per (set, with/without CT) on mean test "
            "accuracy; the paper's verdict applies the same rule to its own values (CraneIntenseye for Tables 8-11, "
            "the OSI Tables 4, 6 and 7 for the transform). yes / partly / no (comparisons where it holds / all).\n\n"
            + _md(shown) + "\n\n" + details + "\n")
    return frame, text


def sweep_and_throughput(experiment_id: str, paper_tables: dict) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of the newest ``sweep`` (Table 3 from the search, its plots) and ``throughput``
    (Table 12) runs in MLflow."""
    from overproj_pipeline.throughput import measure as throughput

    tables, figures, parts = {}, {}, ["# Hyperparameter search (Table 3) and inference speed (Table 12)", ""]
    texts, run_id = mlflow_store.pipeline_texts(experiment_id, "sweep", "tables")
    if "table3" in texts:
        parts += [f"From the `sweep` run {run_id}.", "", texts["table3"]]
        plots, _ = mlflow_store.pipeline_images(experiment_id, "sweep", "sweep")
        for key, image in plots.items():
            figures[f"sweep.{key}"] = image
            parts += [f"![{key}](report/figures/sweep.{key}.png)", ""]
    else:
        parts += ["No `sweep` run in MLflow yet: run `kedro run --pipelines=sweep`.", ""]
    found, run_id = mlflow_store.pipeline_tables(experiment_id, "throughput", "throughput")
    if "table12" in found:
        tables["throughput.table12"] = found["table12"]
        text = throughput.table12_markdown(found["table12"], paper_tables)
        parts += [f"From the `throughput` run {run_id}.", "", text]
    else:
        parts += ["No `throughput` run in MLflow yet: run `kedro run --pipelines=throughput`."]
    return tables, figures, "\n".join(parts) + "\n"


BEYOND_TABLES = ("limit", "seeds", "recipe", "ct_paired", "data_rich", "baselines")


def beyond_section(experiment_id: str) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of the newest ``beyond`` run in MLflow: Table 4 beyond the paper (limit table and
    plot), Table 4 over seeds, the paired CT difference, the data-rich ceiling and the classical baselines."""
    texts, run_id = mlflow_store.pipeline_texts(experiment_id, "beyond", "beyond")
    parts = ["# Beyond the paper: how close is OverProjNet to the limit?", ""]
    if not texts:
        return {}, {}, "\n".join(parts + ["No `beyond` run in MLflow yet: run `kedro run --pipelines=beyond`.", ""])
    found, _ = mlflow_store.pipeline_tables(experiment_id, "beyond", "beyond")
    images, _ = mlflow_store.pipeline_images(experiment_id, "beyond", "beyond")
    parts += [f"From the `beyond` run {run_id}. These rows are not in the paper.", ""]
    figures = {f"beyond.{k}": v for k, v in images.items()}
    for key in BEYOND_TABLES:
        if key in texts:
            parts += [texts[key], ""]
        if key == "limit" and "limit" in images:
            parts += ["![limit](report/figures/beyond.limit.png)", ""]
    return {f"beyond.{k}": v for k, v in found.items() if k in BEYOND_TABLES}, figures, "\n".join(parts)


def build_report(parameters: dict, paper_tables: dict, experiment_id: str) -> dict:
    """``{"markdown", "tables", "figures"}`` of the report, from the MLflow experiment ``experiment_id`` alone."""
    cfg = parameters["report"]
    simulate, annotation_sets = parameters["simulate"], list(parameters.get("annotation_sets") or [])
    sim_sets = [s for s in simulate["sets"] if s not in annotation_sets]
    known = experiment_nodes.known_sets(simulate, annotation_sets)
    results, missing = {}, {}
    # with swept hyperparameters (held under data/, not in MLflow) a grid cell is matched on its axes and epochs
    fields = PARAM_FIELDS if parameters.get("hyperparameter_source", "paper") == "paper" else AXIS_NAMES + ["epochs"]
    # report.results_folder: the experiments with a committed <name>.csv there are read from it, not from MLflow
    committed = fidelity_results.load(Path(cfg["results_folder"])) if cfg.get("results_folder") else {}
    for name in cfg["experiments"]:
        if name not in parameters:
            raise KeyError(f"report.experiments names {name!r}, which has no parameter block")
        specs = run_specs(name, parameters[name], parameters["hyperparameters"], known)
        runs = (committed[name].assign(evaluated=True) if name in committed
                else mlflow_store.child_runs(experiment_id, name))
        results[name], missing[name] = mlflow_store.results_for_specs(specs, runs, fields)
        log.info("report: %s: %d of %d runs found in MLflow", name, len(results[name]), len(specs))
    summaries = mlflow_store.set_summaries(experiment_id, sim_sets)
    t1, t1_md = table1(summaries, paper_tables, sim_sets)
    t2, t2_md = table2(results, annotation_sets, paper_tables)
    t3, t3_md = table3(parameters["hyperparameters"], paper_tables)
    tables = {"table1": t1, "table2": t2, "table3": t3}
    figures: dict[str, np.ndarray] = {}
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    parts = [f"# OverProjNet: our results beside the paper's\n\nRebuilt from the MLflow store alone "
             f"(`kedro run --pipelines=report`, {now}). Cells read ours (± std over seeds) (paper, ours − paper); "
             f"\"{NOT_PUBLIC}\" marks paper values on CraneIntenseye, which is not public.\n", t1_md, t2_md, t3_md]
    if committed:
        parts.insert(1, f"The runs of {', '.join(n for n in cfg['experiments'] if n in committed)} are read from the "
                        f"committed results in `{cfg['results_folder']}/` (`report.results_folder`), not from MLflow.\n")
    for name in cfg["experiments"]:
        t, f, text = experiment_section(name, parameters[name], results[name], missing[name], paper_tables,
                                        annotation_sets)
        tables.update(t)
        figures.update(f)
        parts.append(text)
        if name == cfg["experiments"][0] and cfg.get("beyond", True):  # after Table 4 (train comes first)
            t, f, text = beyond_section(experiment_id)
            tables.update(t)
            figures.update(f)
            parts.append(text)
    if cfg.get("sweep_and_throughput", True):
        t, f, text = sweep_and_throughput(experiment_id, paper_tables)
        tables.update(t)
        figures.update(f)
        parts.append(text)
    c, c_md = conclusions_section(results, paper_tables)
    tables["conclusions"] = c
    parts.append(c_md)
    if cfg.get("qualitative", True):
        images, run_id = mlflow_store.pipeline_images(experiment_id, "qualitative")
        lines = ["# Qualitative frames (Figures 18 and 21)", ""]
        if not images:
            lines.append("No `qualitative` run in MLflow yet: run `kedro run --pipelines=qualitative`.")
        for key, image in images.items():
            figures[f"qualitative.{key}"] = image
            lines += [f"![{key}](report/figures/qualitative.{key}.png)", ""]
        if images:
            lines.insert(2, f"From the `qualitative` run {run_id}: the box, the true projection (star) and each "
                            "architecture's prediction (circle).\n")
        parts.append("\n".join(lines) + "\n")
    return {"markdown": "\n".join(parts), "tables": tables, "figures": figures}
