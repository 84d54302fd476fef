"""`rgb2cad evaluate`: the paper's metrics on an annotated data set, beside baselines.

run (every method on every instance) -> tables (the paper's table, the files) -> report
(an HTML page with every overlay); stage.evaluate is the entry that does all three.
"""

from rgb2cad.pipeline.evaluate.run import METHODS, InstanceResult, run_evaluation
from rgb2cad.pipeline.evaluate.stage import EvaluateConfig, EvaluateSummary, evaluate
from rgb2cad.pipeline.evaluate.tables import bop_csv, markdown_table, tables, write_outputs

__all__ = ["METHODS", "EvaluateConfig", "EvaluateSummary", "InstanceResult", "bop_csv",
           "evaluate", "markdown_table", "run_evaluation", "tables", "write_outputs"]
