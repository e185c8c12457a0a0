"""The paper's evaluation of planning: scores, the comparison of runs, and the figures.

- :mod:`~vpc.evaluation.evaluate`: :func:`evaluate_run`, every test episode planned from its
  first Tg steps and its last frame, scored and aggregated over the seen and unseen goal
  combos; :func:`comparison_table` of several runs;
- :mod:`~vpc.evaluation.metrics`: DTW and RMSE of joint sequences, SSIM and PSNR of frames;
- :mod:`~vpc.evaluation.figures`: a plan's mental simulation (the paper's Figs. 3 and 4),
  its attention and its planning loss as PNGs.

Executed success (the plan made feasible and run in simulation) is ``executor.evaluation.evaluate``'s:
vpc knows tensors and the dataset format only.
"""

from .evaluate import (
    SEEN_COMBOS,
    UNSEEN_COMBOS,
    comparison_table,
    evaluate_run,
    plan_metrics,
    select_episodes,
)
from .figures import save_plan_figures
from .metrics import frame_scores, joint_dtw, joint_rmse

__all__ = ["SEEN_COMBOS", "UNSEEN_COMBOS", "comparison_table", "evaluate_run", "frame_scores",
           "joint_dtw", "joint_rmse", "plan_metrics", "save_plan_figures", "select_episodes"]
