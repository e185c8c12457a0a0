"""Errors raised by the robots package.

The pattern of every package of the project (``vpc.errors``, ``kinematics.errors``,
``executor.errors``): one root per package, a :class:`ValueError` (each is provoked by an input
or an installation the caller can fix), and its subclasses; each message names the fix. The
``vpc-stack`` command line prints any root's message as one line (``error: ...``), exit code 2.
"""

from __future__ import annotations


class RobotsError(ValueError):
    """Base class of every error the robots package raises."""


class SceneError(RobotsError):
    """A scene that cannot be built (unknown split or goal order, bad cells...)."""


class RobotDataNotFound(RobotsError):
    """example-robot-data is not installed where Python can find it."""
