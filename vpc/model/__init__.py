"""The VPC network and its parts, one concept per module, and the checkpoint it is stored in.

From the whole to its parts:

- :mod:`~vpc.model.network`: :class:`VPCNetwork`, one time step and whole rollouts, the losses;
- :mod:`~vpc.model.streams`: the dorsal and ventral streams (visual ConvLSTM + motor LSTM);
- :mod:`~vpc.model.integration`: the integration LSTM that binds the two streams;
- :mod:`~vpc.model.memory`: the visual prediction module and the background memory;
- :mod:`~vpc.model.heads`: the attention and motor read-out heads;
- :mod:`~vpc.model.intention`: the intention s0, its prior and posteriors (free or amortised);
- :mod:`~vpc.model.role_encoder`: the colour-symmetric amortised encoder (``encoder="roles"``);
- :mod:`~vpc.model.place_encoder`: the intention made of the blocks' places alone, in any role
  order (``encoder="places"``, with ``role_inference``);
- :mod:`~vpc.model.layout`: the layout read-out, an auxiliary loss on the intention;
- :mod:`~vpc.model.motor`: the sparse (softmax) motor encoding of joint vectors;
- building blocks: :mod:`~vpc.model.convlstm` (the ConvLSTM cell), :mod:`~vpc.model.deconv`
  (the 6x6 / stride 2 deconvolution), :mod:`~vpc.model.stn` (spatial-transformer read and
  write), :mod:`~vpc.model.resample` (image <-> view resampling);
- :mod:`~vpc.model.checkpoint`: saving a trained network and :func:`load`-ing it back with its
  config and dataset fingerprint.
"""

from .checkpoint import LoadedRun, load, save_checkpoint
from .intention import Gaussian, Intention, kl_normal
from .motor import SparseMotorEncoding
from .network import Losses, Rollout, VPCNetwork

__all__ = ["Gaussian", "Intention", "LoadedRun", "Losses", "Rollout", "SparseMotorEncoding",
           "VPCNetwork", "kl_normal", "load", "save_checkpoint"]
