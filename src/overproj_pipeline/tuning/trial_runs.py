"""One MLflow child run per sweep trial: its parameters, the validation curve it reported and its final state."""

from __future__ import annotations

import time

from overproj_pipeline.tuning.settings import study_arch_loss


class MlflowTrialTracker:
    """A nested MLflow run per trial under the active (parent) run: params, value, state, trial number and study
    name as tags, the per-epoch validation accuracy as ``history_val_acc``."""

    def __init__(self):
        from overproj_pipeline.tracking.mlflow_tracker import MlflowClient

        self.client = MlflowClient()

    def open(self, study_name, key, trial):
        import mlflow

        from overproj_pipeline.core.processes import process_tags
        from overproj_pipeline.tracking.mlflow_tracker import Param, active_experiment_id

        arch, loss = study_arch_loss(key)
        tags = {
            "mlflow.runName": f"{study_name}-trial{trial.number}",
            "study_name": study_name,
            "trial_number": str(trial.number),
            "state": "RUNNING",
            "experiment": "sweep",
            "arch": arch,
            "loss": loss,
            **process_tags(),
        }
        parent = mlflow.active_run()
        if parent:
            tags["mlflow.parentRunId"] = parent.info.run_id
        run = self.client.create_run(active_experiment_id(), tags=tags)
        self.client.log_batch(run.info.run_id, params=[Param(k, str(v)) for k, v in trial.params.items()])
        return run.info.run_id

    def close(self, run_id, study_name, trial):
        from overproj_pipeline.tracking.mlflow_tracker import Metric

        now = int(time.time() * 1000)
        metrics = [Metric("history_val_acc", float(v), now, int(step)) for step, v in trial.intermediate_values.items()]
        if trial.value is not None:
            metrics.append(Metric("value", float(trial.value), now, 0))
        if isinstance(trial.user_attrs.get("best_epoch"), int):
            metrics.append(Metric("best_epoch", float(trial.user_attrs["best_epoch"]), now, 0))
        for i in range(0, len(metrics), 1000):
            self.client.log_batch(run_id, metrics=metrics[i : i + 1000])
        self.client.set_tag(run_id, "state", trial.state.name)
        for attr in ("reason", "stale"):
            if trial.user_attrs.get(attr):
                self.client.set_tag(run_id, attr, str(trial.user_attrs[attr])[:5000])
        status = {"COMPLETE": "FINISHED", "PRUNED": "FINISHED", "FAIL": "FAILED"}.get(trial.state.name, "KILLED")
        self.client.set_terminated(run_id, status)
