"""Test setup: XLA flags for deep kinematic chains on CPU, offscreen GL for MuJoCo's renderer."""

import os

# Deep chains under impl="jax" blow up XLA-CPU compile times without this (set before jax is imported).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import jax  # noqa: E402
import pytest  # noqa: E402

# One persistent XLA cache for the whole test run (each pytest-xdist worker shares it): the many tests that
# build the same tiny learner or env again (every CLI run, every resume) compile each program once.
# It lives beside pytest's own cache (git-ignored); programs are keyed by their HLO, so edits never hit stale ones.
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_CACHE = os.environ.get("MJXCATH_TEST_XLA_CACHE") or os.path.join(_ROOT, ".pytest_cache", "xla")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# the shared checks in helpers.py report their operands on failure, as asserts in the test files do
pytest.register_assert_rewrite("helpers")
