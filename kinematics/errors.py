"""Exceptions of the kinematics layer.

Every error a caller can provoke with bad input is a :class:`ValueError` subclass, so
``except ValueError`` catches them all; each message names the problem and the fix.
"""

from __future__ import annotations


class KinematicsError(Exception):
    """Base class of all errors raised by :mod:`kinematics`."""


class TrajectoryError(KinematicsError, ValueError):
    """A joint trajectory that cannot be used as given."""


class TrajectoryShapeError(TrajectoryError):
    """``times`` is not (N,) or ``q`` is not (N, 8), or N is too small."""


class NonFiniteTrajectoryError(TrajectoryError):
    """``times`` or ``q`` contains NaN or infinity."""


class TimeOrderError(TrajectoryError):
    """``times`` is not strictly increasing."""


class SceneMismatchError(KinematicsError, ValueError):
    """A scene whose blocks/table cannot be used by the collision models."""
