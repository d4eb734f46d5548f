"""Process-wide XLA settings for the scripts (never set at library import)."""

from __future__ import annotations

import os

CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def set_cpu_xla_flags() -> None:
    """On a CPU-only machine, turn off XLA-CPU fusion emitters: deep kinematic chains under MJX ``impl="jax"``
    otherwise compile exponentially slowly. GPU builds of jaxlib reject the flag, so it is set only where no
    NVIDIA device is present, and never over a user's own XLA_FLAGS."""
    if "XLA_FLAGS" in os.environ or os.path.exists("/dev/nvidiactl"):
        return
    os.environ["XLA_FLAGS"] = CPU_FLAG
