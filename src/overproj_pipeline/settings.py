"""Kedro settings for overproj_pipeline."""

from overproj_pipeline.framework.config_loader import ProjectConfigLoader as CONFIG_LOADER_CLASS  # noqa: F401
from overproj_pipeline.framework.hooks import InterruptedRunsHook, StartChecksHook
from overproj_pipeline.framework.mlflow_params import BatchedParamsMlflowHook
from overproj_pipeline.framework.run_tags import RunTagsHook, quiet_upstream
from overproj_pipeline.framework.store_lock import StoreReadyHook
from overproj_pipeline.pipelines import experiment_registry as registry

quiet_upstream()  # upstream warnings and progress bars: see overproj_pipeline.framework.run_tags

# kedro-mlflow's hook, logging each node's parameters in one call (framework/mlflow_params.py): registered last, where
# Kedro registers the plugin's entry-point hook, which is turned off
HOOKS = (StartChecksHook(), InterruptedRunsHook(), RunTagsHook(), StoreReadyHook(), BatchedParamsMlflowHook())
DISABLE_HOOKS_FOR_PLUGINS = ("kedro_mlflow",)

CONFIG_LOADER_ARGS = {
    "base_env": "base",
    "default_run_env": "local",
    # An env (e.g. conf/quick) overrides single keys instead of whole top-level blocks.
    "merge_strategy": {"parameters": "soft"},
    # ${experiments:report} (or :all, :paper) in parameter files: names from the registry, pipelines/experiment_registry.py
    "custom_resolvers": {"experiments": registry.resolve},
}
