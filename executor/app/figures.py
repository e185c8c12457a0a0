"""Pictures of a plan-then-execute result (matplotlib, PNG): the plan's mental simulation, its
attention, motor and loss plots (:mod:`vpc.evaluation.figures`), and a strip of the executed
rollout.

The strip shows eight camera frames evenly spread over the rollout (those recorded every
``render_every`` control ticks), titled by their time, and the goal image last.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from robots.scene import CONTROL_DT
from vpc.evaluation.figures import pyplot, save_plan_figures, save_png

if TYPE_CHECKING:
    from executor.execution.pipeline import Result
    from executor.sim.track import Rollout

STRIP_FRAMES = 8


def rollout_strip(rollout: Rollout, goal_image: np.ndarray, title: str, path: str | Path) -> Path:
    """``executed.png``-style strip: ``STRIP_FRAMES`` frames of ``rollout`` and the goal image."""

    plt = pyplot()
    k = np.linspace(0, len(rollout.frames) - 1, STRIP_FRAMES).round().astype(int)
    fig, axes = plt.subplots(1, len(k) + 1, figsize=(2 * (len(k) + 1), 2.3))
    for ax, i in zip(axes, k):
        ax.imshow(rollout.frames[i])
        ax.set_title(f"t={rollout.frame_ticks[i] * CONTROL_DT:.1f}s", fontsize=8)
    axes[-1].imshow(goal_image)
    axes[-1].set_title("goal", fontsize=8)
    for ax in axes:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    return save_png(fig, path)


def save_result_figures(result: Result, directory: str | Path) -> list[Path]:
    """The plan's figures (:func:`vpc.evaluation.figures.save_plan_figures`) and, when frames of the
    execution were recorded, ``executed.png``; returns the written paths."""

    d = Path(directory)
    paths = list(save_plan_figures(result.plan, d, goal_image=result.goal_image))
    if result.rollout is not None and result.rollout.frames:
        paths.append(rollout_strip(result.rollout, result.goal_image,
                                   f"executed: {result.outcome.reason}", d / "executed.png"))
    return paths
