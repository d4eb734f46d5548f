"""mjxcath: GPU-vectorised catheter navigation (push/pull + rotate) in MuJoCo MJX.

Layers, bottom to top (imports only point down): ``sim`` (catheter, phantoms, physics presets, scene, MuJoCo C
and MJX backends), ``render`` (the top-view renderer), ``envs`` (the env contract, navigation, probes),
``algos`` (DDPG, PPO and their shared loop), ``eval`` (policy loading, rollouts, Table III metrics, media) and
beside it ``bench`` (the measurements of the benchmark scripts), ``cli`` (the command-line entry points).
``policy_file`` and ``numpy_policy`` need NumPy alone.

The public names below are imported lazily, so ``import mjxcath.numpy_policy`` loads neither JAX nor MuJoCo.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    "CATHETER_PRESETS": "mjxcath.sim.catheter",
    "CatheterConfig": "mjxcath.sim.catheter",
    "cathsim": "mjxcath.sim.catheter",
    "tiny": "mjxcath.sim.catheter",
    "CatheterNavigation": "mjxcath.envs",
    "Env": "mjxcath.envs",
    "NavConfig": "mjxcath.envs",
    "State": "mjxcath.envs",
    "make": "mjxcath.envs",
    "NumpyPolicy": "mjxcath.numpy_policy",
    "Phantom": "mjxcath.sim.phantoms",
    "WallGeoms": "mjxcath.sim.phantoms",
    "get_phantom": "mjxcath.sim.phantoms",
    "list_phantoms": "mjxcath.sim.phantoms",
    "register_phantom": "mjxcath.sim.phantoms",
    "PHYSICS_PRESETS": "mjxcath.sim.physics",
    "PhysicsConfig": "mjxcath.sim.physics",
    "UnsupportedOptionError": "mjxcath.sim.physics",
    "get_physics": "mjxcath.sim.physics",
    "SIM_PRESETS": "mjxcath.sim.presets",
    "TRAINING_DEFAULT": "mjxcath.sim.presets",
    "get_sim_preset": "mjxcath.sim.presets",
    "Scene": "mjxcath.sim.scene",
    "build_scene": "mjxcath.sim.scene",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'mjxcath' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
