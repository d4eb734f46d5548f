"""Kept for ``scripts/bench_env.py`` and ``scripts/profile_step.py`` until they move into the package: the
function lives in ``mjxcath.cli.provenance``."""

from mjxcath.cli.provenance import commit

__all__ = ["commit"]
