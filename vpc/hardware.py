"""What this machine computes natively (for the bfloat16 levers of training and planning)."""

from __future__ import annotations

from pathlib import Path


def cpu_has_native_bf16(cpuinfo: str | Path = "/proc/cpuinfo") -> bool | None:
    """Whether this CPU computes bfloat16 natively (AMX-BF16 or AVX512-BF16 in its flags);
    None where that cannot be read (not Linux). Without it, oneDNN falls back to emulation and
    slow reference kernels: on the AVX2-only 2-core development machine (AMD Zen 3) a cpu-preset
    training step ran 4.3x *slower* under bfloat16 autocast than in float32 (2026-12-17,
    ``bench/train_throughput.py --presets cpu --ddp 0 --bf16``: 18.8 vs 4.4 s per batch)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    flags = {f for line in text.splitlines() if line.startswith("flags") for f in line.split(":", 1)[1].split()}
    return bool(flags & {"amx_bf16", "avx512_bf16"})


__all__ = ["cpu_has_native_bf16"]
