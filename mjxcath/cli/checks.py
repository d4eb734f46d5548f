"""Checks the entry points run on their options before any work starts (no env built, nothing written): every
failure is a ``ValueError`` whose message names the option (``--env.phantom``, ``--gamma``) and what it may be.

* ``check_env``: the navigation env's names (phantom, its target, the sim preset) exist;
* ``observation_shapes``: the observation shapes an env config gives, without building the env (pixel shapes
  from the config; the state vector's length from the MuJoCo model alone);
* ``check_options``: every number of a config tree is finite, and the hyper-parameters the configs leave open
  (learning rates, discounts, network sizes) are in range;
* ``check_files``: the files a config names (``init_actor``, ``demos``) exist.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

#: Length of the proprioception vector (``CatheterNavigation.PROPRIO_SIZE``).
PROPRIO_SIZE = 5


def flag(prefix: str, name: str) -> str:
    """The command-line flag of field ``name`` under ``prefix`` (``flag("env.", "max_episode_steps")`` ->
    ``--env.max-episode-steps``)."""
    return "--" + prefix + name.replace("_", "-")


def check_env(nav: Any, prefix: str = "env.") -> None:
    """The phantom, the target and the sim preset of ``nav`` (a ``NavConfig``) exist."""
    from mjxcath.sim.phantoms import get_phantom, list_phantoms
    from mjxcath.sim.phantoms.registry import is_phantom_file
    from mjxcath.sim.presets import SIM_PRESETS

    if is_phantom_file(nav.phantom):
        if not os.path.isfile(os.path.expanduser(nav.phantom)):
            raise ValueError(f"{flag(prefix, 'phantom')} {nav.phantom!r}: no such CathSim phantom file")
    elif nav.phantom not in list_phantoms():
        raise ValueError(
            f"{flag(prefix, 'phantom')} {nav.phantom!r} is not a phantom; choose one of {list_phantoms()} or a "
            "CathSim phantom file PATH/phantomN.xml"
        )
    if nav.sim not in SIM_PRESETS:
        raise ValueError(
            f"{flag(prefix, 'sim')} {nav.sim!r} is not a sim preset; choose one of {sorted(SIM_PRESETS)}"
        )
    if nav.target is not None:
        targets = sorted(get_phantom(nav.phantom).targets)
        if nav.target not in targets:
            raise ValueError(
                f"{flag(prefix, 'target')} {nav.target!r} is not a target of phantom {nav.phantom!r}; choose one "
                f"of {targets}"
            )


def state_obs_size(nav: Any) -> int:
    """Length of the navigation env's state observation (``nq + nv + 6`` of its MuJoCo model)."""
    from mjxcath.sim.phantoms import get_phantom
    from mjxcath.sim.presets import get_sim_preset
    from mjxcath.sim.scene import build_scene

    cath, phys = get_sim_preset(nav.sim)
    model = build_scene(cath, get_phantom(nav.phantom), phys).model
    return int(model.nq + model.nv + 6)


def observation_shapes(nav: Any) -> dict[str, tuple[int, ...]]:
    """``{key: shape}`` of one observation of the navigation env of ``nav`` (``"obs"`` for a single array), as
    ``CatheterNavigation.observation_shape`` gives it, without building the env."""
    img = (nav.image_size, nav.image_size, nav.frame_stack)
    if nav.obs_type == "state":
        return {"obs": (state_obs_size(nav),)}
    shapes: dict[str, tuple[int, ...]] = {"pixels": img}
    if nav.obs_type == "both":
        shapes["state"] = (state_obs_size(nav),)
    if nav.proprio:
        shapes["proprio"] = (PROPRIO_SIZE,)
    return shapes if len(shapes) > 1 else {"obs": img}


def _fields(config: Any, prefix: str) -> list[tuple[str, Any]]:
    """``(flag, value)`` of every leaf field of a (nested) dataclass config."""
    out = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out += _fields(value, f"{prefix}{f.name.replace('_', '-')}.")
        else:
            out.append((flag(prefix, f.name), value))
    return out


#: Ranges of hyper-parameters the algorithm configs do not check themselves: flag suffix -> (low, high, what).
RANGES: dict[str, tuple[float, float, str]] = {
    "lr": (0.0, math.inf, "a learning rate: >= 0"),
    "learning-rate": (0.0, math.inf, "a learning rate: >= 0"),
    "gamma": (0.0, 1.0, "a discount: in [0, 1]"),
    "ou-theta": (0.0, math.inf, ">= 0"),
    "ou-dt": (1e-12, math.inf, "> 0"),
}


def check_options(config: Any, prefix: str = "") -> None:
    """Every number in ``config`` is finite; learning rates, discounts and network sizes are in range."""
    for name, value in _fields(config, prefix):
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | float):
                continue
            if not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v}")
            last = name.rsplit(".", 1)[-1].removeprefix("--")
            key = next((k for k in RANGES if last == k or last.endswith("-" + k)), None)
            if key is not None:
                low, high, what = RANGES[key]
                if not low <= v <= high:
                    raise ValueError(f"{name} must be {what}, got {v}")
            if last in ("cnn-channels", "cnn-kernels", "cnn-strides", "cnn-dense", "hidden", "state-hidden"):
                if v < 1:
                    raise ValueError(f"{name} must hold sizes >= 1, got {value}")


def check_files(config: Any, prefix: str = "") -> None:
    """The policy file of ``init_actor`` and the demonstration files or folders of ``demos`` exist (fields a
    learner's config may have)."""
    actor = getattr(config, "init_actor", None)
    if actor and not os.path.isfile(actor):
        raise ValueError(f"{flag(prefix, 'init_actor')} {actor!r}: no such policy file (policy.npz)")
    for path in getattr(config, "demos", ()) or ():
        if not os.path.exists(path):
            raise ValueError(f"{flag(prefix, 'demos')} {path!r}: no such demonstration file or folder")
