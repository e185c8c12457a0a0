"""Errors raised by the vpc package.

Every error is a :class:`VPCError`, itself a :class:`ValueError`, so a command line can turn
any of them into one clear line (``error: ...``) and exit code 2: the pattern of every package
of the project (``robots.errors``, ``kinematics.errors``, ``executor.errors``).
"""

from __future__ import annotations


class VPCError(ValueError):
    """Base class of every error the vpc package raises on bad input."""


class ConfigError(VPCError):
    """An unknown preset, an unknown or ill-typed config field, or inconsistent values."""


class DatasetError(VPCError):
    """A dataset file that is missing, corrupt, or does not match the expected layout."""


class CheckpointError(VPCError):
    """A checkpoint that is missing, corrupt, or does not fit the config or data it is used with."""


class UnmigratableRunError(CheckpointError):
    """A saved run (checkpoint or ``config.json``) whose format this code cannot upgrade
    (:mod:`vpc.model.migrate`); the message names the run, the field, why, and what to do."""


class RunDirError(VPCError):
    """A run directory that cannot be used as asked (e.g. it exists and ``--resume`` was not given)."""


class LockedError(VPCError):
    """Another process holds the exclusive lock of an output (:func:`vpc.files.exclusive_lock`)."""


class ModelInputError(VPCError):
    """A call of the network with missing or inconsistent inputs (e.g. a prefix longer than the
    rollout, an amortised intention without its frames)."""


class PlanningError(VPCError):
    """Bad input to planning (wrong image size or dtype, a prefix longer than the sequence, an
    unknown protocol field, ...) or a search that diverged."""


class NonFiniteLossError(VPCError):
    """Training produced a NaN or infinite loss; the last good checkpoint is kept."""


def first_line(e: BaseException) -> str:
    """``"TypeName: first line of the message"``: a low-level error in one short line."""
    lines = str(e).strip().strip("'\"").splitlines()
    text = lines[0].strip() if lines else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
