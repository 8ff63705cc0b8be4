"""``beyond``: rows beyond the paper. The pipeline is three experiments on the generic pipeline, added by
``pipeline_registry.py`` from the experiment registry (:mod:`overproj_pipeline.pipelines.experiment_registry`:
``beyond_seeds``: the Table 4 grid over seeds, with and without CT; ``beyond_recipe``: trained on the paper's labels
plus synthetic pairs from a camera fitted to them; ``beyond_data_rich``: trained on every visible pose outside
val/test), and the two nodes made here: the classical baselines (geometry oracle, fitted camera) and one summary
step: seeds with intervals, the paired CT difference, the seed ensembles, and the limit table and plot."""

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.beyond import nodes


def create_pipeline(**kwargs) -> Pipeline:
    return Pipeline(
        [
            node(
                nodes.run_baselines,
                {
                    "specs": "beyond_seeds.run_specs",
                    "simulated_sets": "simulated_sets",
                    "beyond_params": "params:beyond",
                    "annotation_sets": "params:annotation_sets",
                },
                ["beyond.baseline_predictions", "beyond.baseline_results"],
                name="baselines",
                namespace="beyond",
            ),
            node(
                nodes.summarise,
                {
                    "seeds_predictions": "beyond_seeds.predictions",
                    "seeds_results": "beyond_seeds.results",
                    "recipe_predictions": "beyond_recipe.predictions",
                    "recipe_results": "beyond_recipe.results",
                    "data_rich_results": "beyond_data_rich.results",
                    "baseline_results": "beyond.baseline_results",
                    "paper_tables": "paper_tables",
                    "beyond_params": "params:beyond",
                },
                ["beyond.tables", "beyond.figures"],
                name="summarise",
                namespace="beyond",
            ),
        ],
        tags="beyond",
    )
