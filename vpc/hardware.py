"""What this machine computes natively (for the bfloat16 levers of training and planning) and
how many threads it runs at once (for ``--threads``)."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from pathlib import Path

from .errors import ConfigError


def cpu_has_native_bf16(cpuinfo: str | Path = "/proc/cpuinfo") -> bool | None:
    """Whether this CPU computes bfloat16 natively (AMX-BF16 or AVX512-BF16 in its flags);
    None where that cannot be read (not Linux). Without it, oneDNN falls back to emulation and
    slow reference kernels: on the AVX2-only 2-core development machine (AMD Zen 3) a cpu-preset
    training step ran 4.3x *slower* under bfloat16 autocast than in float32
    (``bench/train_throughput.py --presets cpu --ddp 0 --bf16``: 18.8 vs 4.4 s per batch)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    flags = {f for line in text.splitlines() if line.startswith("flags") for f in line.split(":", 1)[1].split()}
    return bool(flags & {"amx_bf16", "avx512_bf16"})


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one, e.g. a
    container's or ``taskset``'s share, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_count(requested: int, flag: str = "--threads", processes: int = 1,
                 warn: Callable[[str], None] | None = None) -> int:
    """The torch thread count to use for ``requested`` (``--threads``): ``requested`` itself,
    or the cores per process (:func:`usable_cores` // ``processes``) where it asks for more,
    with a warning (``warn(message)``; default :func:`warnings.warn`).

    Capped, not refused: the thread count changes the speed alone, and a command line written
    for a larger machine should still run on a smaller one, at the speed that machine allows.
    Not silently: more threads than cores wait on each other at every OpenMP barrier (a plan
    with a thousand threads on two cores ran hundreds of times slower), so a request above the
    cores is a mistake worth pointing out. Refused (:class:`~vpc.errors.ConfigError`): a value < 1 or not an integer.
    """
    if isinstance(requested, bool) or not isinstance(requested, int) or requested < 1:
        raise ConfigError(f"{flag} must be an integer >= 1, not {requested}")
    cores = max(1, usable_cores() // max(1, processes))
    if requested <= cores:
        return requested
    share = "" if processes <= 1 else f" per process of {processes}"
    message = (f"{flag} {requested} is more than the {cores} CPU core(s){share} this machine gives; "
               f"using {cores} (more threads than cores only wait on each other)")
    if warn is None:
        warnings.warn(message, RuntimeWarning, stacklevel=3)
    else:
        warn(message)
    return cores


__all__ = ["cpu_has_native_bf16", "thread_count", "usable_cores"]
