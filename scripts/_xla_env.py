"""Kept for ``scripts/bench_env.py`` and ``scripts/profile_step.py`` until they move into the package: the
settings live in ``mjxcath.cli.process``."""

from mjxcath.cli.process import CPU_FLAG, set_cpu_xla_flags

__all__ = ["CPU_FLAG", "set_cpu_xla_flags"]
