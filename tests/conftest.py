"""Test setup: XLA flags for deep kinematic chains on CPU, offscreen GL for MuJoCo's renderer."""

import os

# Deep chains under impl="jax" blow up XLA-CPU compile times without this (set before jax is imported).
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import pytest  # noqa: E402

# the shared checks in helpers.py report their operands on failure, as asserts in the test files do
pytest.register_assert_rewrite("helpers")
