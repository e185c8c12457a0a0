"""The set-up the model-on-episodes benches share: a run and a split's probed episodes.

``bench/plan_precision.py``, ``bench/inference_gain.py`` and ``bench/planning_loss.py`` take the
same arguments (a run directory, ``--data``, ``--episodes``, ``--threads``, ``--json``) and
start the same way: torch threads set, the run's network loaded in eval mode, the episodes
chosen round-robin over the goal combos (:class:`executor.evaluation.probe.ProbeSet`).
"""

from __future__ import annotations

import argparse
from typing import Any


def parser(doc: str, episodes: int) -> argparse.ArgumentParser:
    """An argument parser with the shared arguments (``episodes``: the default ``--episodes``)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=episodes)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    return ap


def model_and_episodes(a: argparse.Namespace) -> tuple[Any, Any]:
    """The run's network (eval mode) and the probed episodes of ``a.data``, with ``a.threads``
    torch threads."""
    import torch

    import vpc
    from executor.evaluation.probe import ProbeSet

    torch.set_num_threads(a.threads)
    model = vpc.load(a.run).model.eval()
    return model, ProbeSet.from_dataset(vpc.read_dataset(a.data), a.episodes)
