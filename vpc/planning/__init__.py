"""Goal-directed planning by error regression (the paper's planning).

Given the first Tg observed frames and joint readings of a scene and one goal image, only the
intention (mu, sigma) of s0 is optimised, with the network's weights frozen, to lower

    L_p = sum_{t = k}^{Tg - 1} (L_v,t + L_m,t)  +  L_v,Te  +  beta * KL(q || p)

(the observed prefix must be predicted, the last step must look like the goal). The plan is
the mental simulation of the best intention found: frames, attention and decoded joints.

One concept per module:

- :mod:`~vpc.planning.protocol`: :class:`Protocol`, the numbers of the search (the paper's
  defaults, written once; :func:`default_epochs`, :func:`paper_protocol`);
- :mod:`~vpc.planning.plan`: :class:`Plan`, the result, with its ``.npz`` I/O;
- :mod:`~vpc.planning.problem`: the targets of N episodes and the loss L_p;
- :mod:`~vpc.planning.search`: :func:`plan` / :func:`plan_batch`, the error regression, one
  function per pass;
- :mod:`~vpc.planning.simulate`: :func:`simulate`, one given intention without a search.

What it costs, measured: docs/planning_quality.md and ``bench/plan_latency.py``.
"""

from ..errors import PlanningError
from .plan import Plan
from .problem import PLAN_LOSS_FIELDS, Problem
from .protocol import PAPER_EPOCHS, Protocol, ProtocolFields, default_epochs, paper_protocol
from .search import episode_seeds, plan, plan_batch
from .simulate import simulate

__all__ = ["PAPER_EPOCHS", "PLAN_LOSS_FIELDS", "Plan", "PlanningError", "Problem", "Protocol", "ProtocolFields", "default_epochs",
           "episode_seeds", "paper_protocol", "plan", "plan_batch", "simulate"]
