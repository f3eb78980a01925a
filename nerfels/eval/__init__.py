"""Evaluation: per-pair pose errors, the paper's and the standard summaries, reports.

    from nerfels.eval import run_evaluation
    from nerfels.methods import MethodContext
    results = run_evaluation("../shared/data/hololens-000", "pairs.csv", "pnp",
                             MethodContext(features="sift"), "runs/holo-sift", workers=2)
    results["summary"]["median_r_err_deg"], results["summary"]["cutoffs"]["0.25"]
"""

from nerfels.eval.harness import run_config, run_evaluation
from nerfels.eval.metrics import pose_auc, summarize
from nerfels.eval.report import compare_runs, format_table, load_results, plot_curves, write_table

__all__ = [
    "compare_runs",
    "format_table",
    "load_results",
    "plot_curves",
    "pose_auc",
    "run_config",
    "run_evaluation",
    "summarize",
    "write_table",
]
