"""Test setup: XLA flags for deep kinematic chains on CPU, offscreen GL for MuJoCo's renderer."""

import os

# Deep chains under impl="jax" blow up XLA-CPU compile times without the first flag (set before jax is imported).
# The second compiles without LLVM's optimisations: the suite compiles hundreds of small programs and runs each
# for a few steps, and compiling them is most of its time (a cold-cache run of tests/test_env_options.py: 55 s
# optimised, 28 s not). Results agree to float32 rounding; the tests that compare runs bit for bit compare runs
# compiled alike.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false --xla_backend_optimization_level=0")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

# One persistent XLA cache for the whole test run, shared by the pytest-xdist workers and, through the environment,
# by the processes the tests start (every CLI run, every kill-and-resume): the many tests that build the same tiny
# learner or env again compile each program once. It lives beside pytest's own cache (git-ignored); programs are
# keyed by their HLO and the XLA flags, so edits never hit stale ones.
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_CACHE = os.environ.get("MJXCATH_TEST_XLA_CACHE") or os.path.join(_ROOT, ".pytest_cache", "xla")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import pytest  # noqa: E402  (jax, imported by the tests, reads the three settings above from the environment)

# the shared checks in helpers.py report their operands on failure, as asserts in the test files do
pytest.register_assert_rewrite("helpers")

# The test files that take longest on a 2-core CPU (seconds with a cold XLA cache, measured with --durations),
# collected first: ``-n 2 --dist loadfile`` hands out whole files in collection order, and longest-first keeps
# both workers busy to the end instead of leaving one of them a long file at the tail.
_LONGEST_FIRST = (
    "test_cli.py",  # ~50 s
    "test_ppo_options.py",  # ~50 s
    "test_reliability.py",  # ~45 s
    "test_env_options.py",  # ~37 s
    "test_parity.py",  # ~35 s
    "test_algos_common.py",  # ~35 s
    "test_reliability_eval.py",  # ~32 s
    "test_demos_bc.py",  # ~32 s
    "test_render.py",  # ~31 s
    "test_loop.py",  # ~28 s
    "test_evaluate.py",  # ~26 s
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its own order
