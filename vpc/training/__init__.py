"""Training a VPC network, and exporting a trained run for shipping.

- :mod:`~vpc.training.loop`: :func:`train`, L = L_v + L_m + beta KL(q || p) by Adam, resumable
  and data-parallel, with the optimiser, the learning-rate schedule and the layout warm start;
- :mod:`~vpc.training.average`: :func:`~vpc.training.average.average_run`, the uniform mean of a
  run's weight snapshots (``--snapshot-every``) as a run of its own (``vpc-stack average``);
- :mod:`~vpc.training.export`: :func:`~vpc.training.export.export_run`, a run's weights without
  the optimiser state (optionally float16), loadable by :func:`vpc.load`; also a command,
  ``python -m vpc.training.export RUN OUT [--fp32]`` (so this package does not import it).
"""

from .loop import TrainResult, train

__all__ = ["TrainResult", "train"]
