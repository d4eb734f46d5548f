"""Simulation: the parametric catheter, vessel phantoms, physics options and presets, the compiled scene, the
physics backends (MJX ``jax``/``warp`` and MuJoCo C) and the fidelity checks of fast presets."""
