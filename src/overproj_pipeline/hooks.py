"""Project hooks."""

from kedro.framework.hooks import hook_impl

from overproj_pipeline.pipelines import runtime


class ParameterCaptureHook:
    """Hands the run's resolved parameters to pipeline construction.

    Pipelines such as ``simulate`` create one namespace per configured set, so they need the
    parameters (including ``--env`` and ``--params``) before Kedro assembles them.
    """

    @hook_impl(tryfirst=True)
    def after_context_created(self, context) -> None:
        # Not `context.params`: that property builds every pipeline to validate parameters.
        runtime.set_parameters(context.config_loader["parameters"])
