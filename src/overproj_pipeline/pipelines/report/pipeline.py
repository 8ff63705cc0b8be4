"""``report``: one node, MLflow store -> data/08_reporting/report.md (tables and figures beside it)."""

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.report import nodes


def create_pipeline(**kwargs) -> Pipeline:
    return Pipeline(
        [node(nodes.build_report, ["parameters", "paper_tables"], "report", name="build_report")], tags="report"
    )
