"""The report: every table and figure of the experiments, rebuilt from the MLflow store, beside the paper.

:func:`build_report` reads each experiment's runs back from MLflow (:mod:`overproj_pipeline.tracking.store`), lays
them out with the experiment's own table and figure layouts, and adds Tables 1-3 (data and presets), the paper's
conclusions of Tables 7-11 checked on our runs, and the qualitative frames logged by ``qualitative``.

The grids and presets are this report's parameters (its ``--env``); the runs shown may be another profile's
(:mod:`overproj_pipeline.reporting.profiles`, ``report.profile``), and every title says whose.
"""

from __future__ import annotations

import logging
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from overproj_pipeline.core.config import known_sets
from overproj_pipeline.core.experiment import AXIS_NAMES, PARAM_FIELDS, run_specs, validate_experiment
from overproj_pipeline.reporting import conclusions, layouts, profiles, tables as report
from overproj_pipeline.reporting.tables import unsigned_zeros
from overproj_pipeline.tracking import store as mlflow_store

log = logging.getLogger(__name__)

CRI_SETS = {"CRI_Set01": "CRI/Set01", "CRI_Set02": "CRI/Set02"}
NOT_PUBLIC = "CRI only"  # a paper value on CraneIntenseye, whose files are not here


def _md(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True)


def _beside(ours, paper) -> str:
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
        b = {k: _beside(row[k], paper.get(k)) for k in row if k != "set"}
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
        f'read "{NOT_PUBLIC}".\n\n' + _md(pd.DataFrame(shown)) + "\n"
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
                "batch_size": _beside(hp["batch_size"], ref.get("batch_size")),
                "lr": _beside(hp["lr"], ref.get("lr")),
                "scheduler": hp["scheduler"]
                + (f" ({ref['scheduler']})" if ref and ref["scheduler"] != hp["scheduler"] else ""),
                "eps": _beside(hp["eps"], ref.get("adamw_eps")),
                "weight_decay": _beside(hp["weight_decay"], ref.get("weight_decay")),
            }
        )
    frame = pd.DataFrame(rows)
    title = "## Table 3: optimiser presets (AdamW" + (f"; {source}" if source else "") + ")"
    text = (
        f"{title}\n\nOurs (paper, where it differs). `one_cycle_momentum` is the "
        "paper's one-cycle with AdamW's β1 cycled as its reference trainer ran it; `linear` and `M/mhoe` come "
        "from the paper's text.\n\n" + _md(frame) + "\n"
    )
    return frame, text


def _missing_sets(annotation_sets: list[str]) -> dict[str, str]:
    return {s: NOT_PUBLIC if s not in annotation_sets else "not run" for s in CRI_SETS}


def _titled(layout, choice: profiles.Choice) -> dict:
    """The layout (a dict) with the profile and epochs of the runs shown in its title."""
    spec = layout.model_dump()
    spec["title"] = f"{spec['title']} ({choice.label})"
    return spec


def _found_line(name: str, choice: profiles.Choice, total: int, requested: str) -> str:
    """``N of M runs of the grid found in MLflow (...): <profile, epochs> (why).``"""
    line = f"{len(choice.results)} of {total} runs of the grid found in MLflow (`tags.experiment = '{name}'`)"
    if choice.results.empty:
        return line + f" for the {choice.label} ({choice.why})."
    line += f": {choice.label} ({choice.why})."
    if choice.profile != requested and not choice.committed:
        line += (
            f" The grid is this report's ({requested} profile); `kedro run --pipelines=report"
            f"{profiles.env_option(choice.profile)}` reports the {choice.profile} profile's own grid."
        )
    return line


def experiment_section(
    name: str,
    experiment: dict,
    choice: profiles.Choice,
    paper_tables: dict,
    annotation_sets: list[str],
    requested: str = profiles.BASE_PROFILE,
    used: str | None = None,
) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of one experiment from the runs of its grid ``choice`` shows (one profile's, read
    from MLflow); ``requested``: this report's profile; ``used``: the profile of the other experiments' runs where
    it is not this report's (the hint for a grid without runs names it too)."""
    exp = validate_experiment(name, experiment)
    results, missing = choice.results, choice.missing
    total = len(results) + len(missing)
    parts = [f"# `{name}`", "", _found_line(name, choice, total, requested)]
    if choice.others:
        parts.append(
            "Also in MLflow: "
            + "; ".join(f"{other} ({n} of {total} runs)" for other, n in choice.others)
            + "; pick one with `--params report.profile=<profile>` (and `report.epochs=<n>`)."
        )
    if not missing.empty:
        command = profiles.train_command(name, choice, requested, exp.epochs)
        same = choice.command.replace("--pipeline=", "--pipelines=") == command
        came_from = (
            f"; the runs found came from `{choice.command}`"
            if choice.command and not same and not results.empty
            else ""
        )
        hint = f"`{command}` ({choice.label}{came_from})"
        if results.empty and used and used != choice.profile:
            hint = (
                f"`kedro run --pipelines={name}{profiles.env_option(used)}` ({used} profile, as the runs above) "
                f"or {hint}"
            )
        parts.append(
            f"Missing (not trained, or not evaluated yet): {', '.join(missing['run_name'][:20])}"
            + (" ..." if len(missing) > 20 else "")
            + f"; run {hint}."
        )
    tables, images = {}, {}
    if results.empty:
        return tables, images, "\n".join(parts) + "\n"
    for table, layout in exp.tables.items():
        try:
            frame, text = layouts.make_table(
                results, paper_tables, _titled(layout, choice), f"{name}.{table}", _missing_sets(annotation_sets)
            )
        except report.NoMatchingRuns as err:
            parts += ["", f"{table}: {err}"]
            continue
        tables[f"{name}.{table}"] = frame
        parts += ["", text]
    for figure, layout in exp.figures.items():
        key, spec = f"{name}.{figure}", _titled(layout, choice)
        try:
            images[key] = layouts.make_figure(results, spec, key)
        except ValueError as err:  # no runs, or no pairs with and without CT
            parts += ["", f"{figure}: not drawn ({err})"]
            continue
        parts += ["", f"## {spec['title']}", "", f"![{spec['title']}](report/figures/{key}.png)"]
    return tables, images, "\n".join(parts) + "\n"


def conclusions_section(
    results: dict[str, pd.DataFrame], paper_tables: dict, labels: dict[str, str] | None = None
) -> tuple[pd.DataFrame, str]:
    """Each of the paper's conclusions (Tables 7-11): the paper's verdict (from its values) beside ours
    (``labels``: ``{experiment: profile and epochs of its runs}``, shown beside each of ours)."""
    paper = conclusions.paper_results(paper_tables)
    labels = labels or {}
    rows = []
    for table, (claim, check, experiment) in conclusions.CLAIMS.items():
        theirs = check(paper[table])
        ours_runs = results.get(experiment)
        ours = check(ours_runs) if ours_runs is not None and not ours_runs.empty else conclusions.Verdict(0, 0)
        source = "OSI" if table == "table7" else "CRI"
        where = f"{experiment}: {labels[experiment]}" if experiment in labels else experiment
        rows.append(
            {
                "table": table,
                "claim": claim,
                "paper": f"{theirs.text()} ({source})",
                "ours": f"{ours.text()} ({where})",
                "ours_details": "; ".join(ours.details),
                "paper_details": "; ".join(theirs.details),
            }
        )
    frame = pd.DataFrame(rows)
    shown = frame[["table", "claim", "paper", "ours"]]
    details = "\n".join(f"- **{r['table']}**, ours: {r['ours_details'] or 'no runs'}" for r in rows)
    checked = {experiment for _, _, experiment in conclusions.CLAIMS.values()}
    shown_labels = sorted({v for k, v in labels.items() if k in checked})
    title = "# Conclusions of the paper, checked" + (f" (ours: {'; '.join(shown_labels)})" if shown_labels else "")
    text = (
        f"{title}\n\nEach claim is checked per (set, with/without CT) on mean test "
        "accuracy; the paper's verdict applies the same rule to its own values (CraneIntenseye for Tables 8-11, "
        "the OSI Tables 4, 6 and 7 for the transform). yes / partly / no (comparisons where it holds / all).\n\n"
        + _md(shown)
        + "\n\n"
        + details
        + "\n"
    )
    return frame, text


def _from_run(pipeline: str, run_id: str) -> str:
    """``the `sweep` run <id> (quick profile)``."""
    return f"the `{pipeline}` run {run_id} ({profiles.label(mlflow_store.run_profile(run_id))})"


def _no_run(pipeline: str, requested: str, used: str | None = None) -> str:
    """No run yet: the command of this report's profile, and of ``used`` (the profile of the runs shown) first."""
    hint = f"`kedro run --pipelines={pipeline}{profiles.env_option(requested)}`"
    if used and used != requested:
        hint = (
            f"`kedro run --pipelines={pipeline}{profiles.env_option(used)}` ({used} profile, as the runs above) "
            f"or {hint} ({requested} profile)"
        )
    return f"No `{pipeline}` run in MLflow yet: run {hint}."


def _committed_sweep(folder: Path) -> tuple[dict, list[str]]:
    """(figures, Markdown lines) of the committed sweep results in ``folder`` (tools/sweep_results.py)."""
    import cv2

    from overproj_pipeline.reporting import sweep_vs_paper

    paired = sweep_vs_paper.markdown(pd.read_csv(folder / "sweep_vs_paper.csv"), "sweep_vs_paper")
    parts = [f"From the committed results in `{folder.as_posix()}/` (`report.sweep_results`).", ""]
    parts += [unsigned_zeros((folder / "table3.md").read_text()), paired]
    figures = {}
    for path in sorted((folder / "figures").glob("*.png")):
        figures[f"sweep.{path.stem}"] = cv2.imread(str(path))
        parts += [f"![{path.stem}](report/figures/sweep.{path.stem}.png)", ""]
    return figures, parts


def sweep_and_throughput(
    experiment_id: str,
    paper_tables: dict,
    requested: str = profiles.BASE_PROFILE,
    used: str | None = None,
    sweep_results: str | None = None,
) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of the newest ``sweep`` (Table 3 from the search), ``sweep_vs_paper`` and the
    sweep's plots, then the newest ``throughput`` (Table 12) run in MLflow, of any profile (each named);
    ``requested``: this report's profile. ``sweep_results`` (e.g. ``results/sweep``): the sweep's part from those
    committed files instead."""
    from overproj_pipeline.reporting import table12

    tables, figures, parts = {}, {}, ["# Hyperparameter search (Table 3) and inference speed (Table 12)", ""]
    texts, run_id = ({}, "") if sweep_results else mlflow_store.pipeline_texts(experiment_id, "sweep", "tables")
    if sweep_results:
        figures, lines = _committed_sweep(Path(sweep_results))
        parts += lines
    elif "table3" in texts:
        parts += [f"From {_from_run('sweep', run_id)}.", "", unsigned_zeros(texts["table3"])]
        paired, paired_id = mlflow_store.pipeline_texts(experiment_id, "sweep_vs_paper", "tables")
        if "sweep_vs_paper" in paired:
            parts += [f"From {_from_run('sweep_vs_paper', paired_id)}.", "", paired["sweep_vs_paper"]]
        else:
            parts += [_no_run("sweep_vs_paper", requested, used), ""]
        plots, _ = mlflow_store.pipeline_images(experiment_id, "sweep", "sweep")
        for key, image in plots.items():
            figures[f"sweep.{key}"] = image
            parts += [f"![{key}](report/figures/sweep.{key}.png)", ""]
    else:
        parts += [_no_run("sweep", requested, used), ""]
    found, run_id = mlflow_store.pipeline_tables(experiment_id, "throughput", "throughput")
    if "table12" in found:
        tables["throughput.table12"] = found["table12"]
        text = table12.table12_markdown(found["table12"], paper_tables)
        parts += [f"From {_from_run('throughput', run_id)}.", "", text]
    else:
        parts += [_no_run("throughput", requested, used)]
    return tables, figures, "\n".join(parts) + "\n"


BEYOND_TABLES = ("limit", "seeds", "recipe", "ct_paired", "data_rich", "baselines")


def beyond_section(
    experiment_id: str, requested: str = profiles.BASE_PROFILE, used: str | None = None
) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of the newest ``beyond`` run in MLflow: Table 4 beyond the paper (limit table and
    plot), Table 4 over seeds, the paired CT difference, the data-rich ceiling and the classical baselines."""
    texts, run_id = mlflow_store.pipeline_texts(experiment_id, "beyond", "beyond")
    parts = ["# Beyond the paper: how close is OverProjNet to the limit?", ""]
    if not texts:
        return {}, {}, "\n".join(parts + [_no_run("beyond", requested, used), ""])
    found, _ = mlflow_store.pipeline_tables(experiment_id, "beyond", "beyond")
    images, _ = mlflow_store.pipeline_images(experiment_id, "beyond", "beyond")
    parts += [f"From {_from_run('beyond', run_id)}. These rows are not in the paper.", ""]
    figures = {f"beyond.{k}": v for k, v in images.items()}
    for key in BEYOND_TABLES:
        if key in texts:
            parts += [unsigned_zeros(texts[key]), ""]
        if key == "limit" and "limit" in images:
            parts += ["![limit](report/figures/beyond.limit.png)", ""]
    return {f"beyond.{k}": v for k, v in found.items() if k in BEYOND_TABLES}, figures, "\n".join(parts)


def _committed(folder: Path) -> dict[str, pd.DataFrame]:
    """``{experiment: results}`` of every ``<experiment>.csv`` in ``folder``, as ``tools.fidelity_results`` exports
    them (read here: the report sits below the tools)."""
    return {p.stem: pd.read_csv(p) for p in sorted(folder.glob("*.csv"))}


def report_command(command: str | None, requested: str) -> str:
    """The report's command as typed (its parent run's ``kedro_command``), with ``--env`` where the tag lacks it."""
    return mlflow_store.command_with_env(command or "kedro run --pipelines=report", requested)


def _header(command: str, requested: str, wanted: str, epochs, choices: dict[str, profiles.Choice]) -> str:
    """The report's header: the command, this report's profile and the profile and epochs of each experiment's runs."""
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    by_label: dict[str, list[str]] = {}
    for name, choice in choices.items():
        key = choice.label if not choice.results.empty else "no runs"
        by_label.setdefault(key, []).append(f"`{name}`")
    env = "no `--env`" if requested == profiles.BASE_PROFILE else f"`--env {requested}`"
    pick = f"`report.profile: {wanted}`" + (f", `report.epochs: {epochs}`" if epochs is not None else "")
    lines = [
        f"# OverProjNet: our results beside the paper's\n\nRebuilt from the MLflow store alone (`{command}`, "
        f'{now}). Cells read ours (± std over seeds) (paper, ours − paper); "{NOT_PUBLIC}" marks paper values '
        "on CraneIntenseye, which is not public.\n",
        f"Profile of this report: {requested} ({env}: the grids and presets below are its parameters). "
        f"Runs shown, of any profile ({pick}):\n",
    ]
    lines += [f"- {key}: {', '.join(names)}" for key, names in by_label.items()]
    return "\n".join(lines) + "\n"


def build_report(
    parameters: dict,
    paper_tables: dict,
    experiment_id: str,
    profile: str = profiles.BASE_PROFILE,
    command: str | None = None,
) -> dict:
    """``{"markdown", "tables", "figures"}`` of the report, from the MLflow experiment ``experiment_id`` alone.

    ``profile``: this report's profile (the env of its ``kedro run``), ``command``: its ``kedro_command`` tag."""
    cfg = parameters["report"]
    wanted, epochs = profiles.options(cfg)
    simulate, annotation_sets = parameters["simulate"], list(parameters.get("annotation_sets") or [])
    sim_sets = [s for s in simulate["sets"] if s not in annotation_sets]
    known = known_sets(simulate, annotation_sets)
    choices: dict[str, profiles.Choice] = {}
    # a grid cell is matched on its axes and presets, not its epochs (a profile's), so every profile's runs are found;
    # with swept hyperparameters (held under data/, not in MLflow) on its axes alone
    fields = PARAM_FIELDS if parameters.get("hyperparameter_source", "paper") == "paper" else AXIS_NAMES
    # report.results_folder: the experiments with a committed <name>.csv there are read from it, not from MLflow
    committed = _committed(Path(cfg["results_folder"])) if cfg.get("results_folder") else {}
    for name in cfg["experiments"]:
        if name not in parameters:
            raise KeyError(f"report.experiments names {name!r}, which has no parameter block")
        specs = run_specs(name, parameters[name], parameters["hyperparameters"], known)
        if name in committed:
            found = mlflow_store.profiles_for_specs(
                specs, committed[name].assign(evaluated=True), fields, cfg["results_folder"]
            )
        else:
            found = mlflow_store.profiles_for_specs(specs, mlflow_store.child_runs(experiment_id, name, True), fields)
        choices[name] = profiles.choose(found, specs, wanted, profile, epochs, committed=name in committed)
        log.info(
            "report: %s: %d of %d runs found in MLflow (%s)",
            name,
            len(choices[name].results),
            len(specs),
            choices[name].label,
        )
    results = {name: c.results for name, c in choices.items()}
    # the profile most of the runs shown are of, where this report's profile has none: hints for what is not run yet
    shown = Counter(c.profile for c in choices.values() if not c.results.empty and not c.committed)
    used = shown.most_common(1)[0][0] if shown and profile not in shown else None
    labels = {name: c.label for name, c in choices.items() if not c.results.empty}
    summaries = mlflow_store.set_summaries(experiment_id, sim_sets)
    sim_profiles = sorted({mlflow_store.run_profile(s.get("run_id")) for s in summaries.values()})
    t1, t1_md = table1(
        summaries,
        paper_tables,
        sim_sets,
        f"`simulate` runs of the {', '.join(sim_profiles)} profile" if sim_profiles else "",
        f"kedro run --pipelines=simulate{profiles.env_option(profile)}",
    )
    t2, t2_md = table2(
        results,
        annotation_sets,
        paper_tables,
        f"sizes from the runs of: {'; '.join(sorted(set(labels.values())))}" if labels else "",
    )
    t3, t3_md = table3(parameters["hyperparameters"], paper_tables, f"this report's {profile} profile")
    tables = {"table1": t1, "table2": t2, "table3": t3}
    figures: dict[str, np.ndarray] = {}
    parts = [_header(report_command(command, profile), profile, wanted, epochs, choices), t1_md, t2_md, t3_md]
    if committed:
        names = ", ".join(n for n in cfg["experiments"] if n in committed)
        parts.insert(
            1,
            f"The runs of {names} are read from the committed results in `{cfg['results_folder']}/` "
            "(`report.results_folder`), not from MLflow.\n",
        )
    for name in cfg["experiments"]:
        t, f, text = experiment_section(
            name, parameters[name], choices[name], paper_tables, annotation_sets, profile, used
        )
        tables.update(t)
        figures.update(f)
        parts.append(text)
        if name == cfg["experiments"][0] and cfg.get("beyond", True):  # after Table 4 (train comes first)
            t, f, text = beyond_section(experiment_id, profile, used)
            tables.update(t)
            figures.update(f)
            parts.append(text)
    if cfg.get("sweep_and_throughput", True):
        t, f, text = sweep_and_throughput(experiment_id, paper_tables, profile, used, cfg.get("sweep_results"))
        tables.update(t)
        figures.update(f)
        parts.append(text)
    c, c_md = conclusions_section(results, paper_tables, labels)
    tables["conclusions"] = c
    parts.append(c_md)
    if cfg.get("qualitative", True):
        images, run_id = mlflow_store.pipeline_images(experiment_id, "qualitative")
        lines = ["# Qualitative frames (Figures 18 and 21)", ""]
        if not images:
            lines.append(_no_run("qualitative", profile, used))
        for key, image in images.items():
            figures[f"qualitative.{key}"] = image
            lines += [f"![{key}](report/figures/qualitative.{key}.png)", ""]
        if images:
            lines.insert(
                2,
                f"From {_from_run('qualitative', run_id)}: the box, the true projection (star) and each "
                "architecture's prediction (circle).\n",
            )
        parts.append("\n".join(lines) + "\n")
    return {"markdown": "\n".join(parts), "tables": tables, "figures": figures}
