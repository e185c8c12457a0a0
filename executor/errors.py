"""Errors raised by the executor package.

The pattern of every package of the project (``robots.errors``, ``kinematics.errors``,
``vpc.errors``): one root per package, a :class:`ValueError` (each is provoked by an input the
caller can fix), and its subclasses; each message names the fix. The ``vpc-stack`` command
line (:mod:`executor.app.cli`) prints any root's message as one line, exit code 2.
"""

from __future__ import annotations


class ExecutorError(ValueError):
    """Base class of every error the executor package raises."""


class PipelineError(ExecutorError):
    """Bad input to plan-then-execute: the goal, the goal image, the checkpoint or the plan."""


class LocalisationError(ExecutorError):
    """A camera image in which the blocks cannot be localised (a block not found, not RGB)."""


class CollectError(ExecutorError):
    """Bad collection arguments, or an output that cannot be written or resumed."""
