"""The navigation env under MuJoCo Playground's ``MjxEnv`` contract: ``CathNavPlayground``.

    from mujoco_playground import wrapper
    from mjxcath.adapters.playground import CathNavPlayground
    env = CathNavPlayground(phantom="arch2", obs_type="state")
    train_env = wrapper.wrap_for_brax_training(env, episode_length=300)   # Playground's own wrappers
    # brax.training.agents.ppo.train.train(env, ..., wrap_env_fn=wrapper.wrap_for_brax_training)

Playground's wrappers count episodes (``EpisodeWrapper``) and reset ended envs themselves
(``BraxAutoResetWrapper``), so this env never auto-resets and applies no episode cap of its own (the navigation
env with ``auto_reset=False``): ``done`` is 1 when the head reaches the target or the simulation diverges (then
the wrapper's reset replaces the diverged state). The wrappers' ``info["steps"]`` / ``info["truncation"]`` are
theirs: the env leaves ``steps`` as it gets it. A wrapper that resets ``data`` and ``obs`` alone (Playground's
default, ``full_reset=False``) leaves the env's own bookkeeping behind; ``step`` notices (the head it recorded is
not the head of the data it is given) and restarts that bookkeeping from the data (last head, frame stack), so
the shaping term and stacked frames of a new episode are those of a reset. Observations are those of the
navigation env (``observation_size``: an int for the state vector, a dict of shapes for pixels/proprio).
Needs the ``playground`` extra (``pip install 'mjxcath[playground]'``).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from typing import Any

import jax
import jax.numpy as jnp
import mujoco

from mjxcath.envs.base import State as NavState
from mjxcath.envs.navigation import CatheterNavigation, NavConfig
from mjxcath.extras import require

_pg = require("mujoco_playground", "mjxcath.adapters.playground")

State = _pg.State


class CathNavPlayground(_pg.MjxEnv):
    """``CatheterNavigation`` as a MuJoCo Playground ``MjxEnv`` (see the module docstring).

    Keyword arguments are ``NavConfig`` fields (or ``config=NavConfig(...)``); ``num_envs`` sizes the MuJoCo Warp
    contact pool and the MuJoCo C backend's batch (the number of envs the wrappers will vmap), ``training=True``
    gives the training env's staggered starts (its episode cap is the wrapper's ``episode_length``)."""

    def __init__(self, *, config: NavConfig | None = None, training: bool = False, **overrides: Any) -> None:
        nav = dataclasses.replace(config if config is not None else NavConfig(), **overrides)
        self.env = CatheterNavigation(nav, training=training, auto_reset=False)
        phys = self.env.scene.physics
        # what MjxEnv.__init__ keeps of a Playground config: the control and physics steps (the env's own
        # config is the NavConfig, ``self.env.config``)
        self._ctrl_dt, self._sim_dt = phys.control_dt, phys.timestep
        self._xml_path: str | None = None

    # ---------------------------------------------------------------- MjxEnv contract
    def reset(self, rng: jax.Array) -> State:
        """A new episode (the navigation env's reset)."""
        return self._to_playground(self.env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step; never resets (the wrappers do)."""
        env = self.env
        info = dict(state.info)
        ro = env.physics.readout(state.data)
        fresh = jnp.any(ro.head != info["head"])  # the wrapper swapped in a reset's data: restart bookkeeping
        info["head"] = jnp.where(fresh, ro.head, info["head"])
        if "render_state" in info:
            restarted = env.render_state_of(ro).astype(info["render_state"].dtype)
            info["render_state"] = jnp.where(fresh, restarted, info["render_state"])
        inner = env.step(self._to_mjxcath(state.replace(info=info)), action)
        out = self._to_playground(inner)
        # keys a wrapper added stay (its step count, metrics of its own); the EpisodeWrapper counts the steps
        return out.replace(
            metrics={**state.metrics, **out.metrics}, info={**out.info, "steps": state.info["steps"]}
        )

    @property
    def xml_path(self) -> str:
        """The scene's MJCF, written once to a temporary file (the model is assembled in code)."""
        if self._xml_path is None:
            fd, path = tempfile.mkstemp(prefix="mjxcath_scene_", suffix=".xml")
            os.close(fd)
            with open(path, "w") as f:
                f.write(self.env.scene.spec.to_xml())
            self._xml_path = path
        return self._xml_path

    @property
    def action_size(self) -> int:
        """Push/pull and rotate."""
        return self.env.action_size

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The scene's MuJoCo model."""
        return self.env.mj_model

    @property
    def mjx_model(self) -> Any:
        """The MJX model of the MuJoCo Warp / MJX backends; None on MuJoCo C (``impl="c"``), which has none."""
        return getattr(self.env.physics, "mjx_model", None)

    # ---------------------------------------------------------------- conversions
    @staticmethod
    def _to_playground(s: Any) -> State:
        return State(
            data=s.data, obs=s.obs, reward=s.reward, done=s.done, metrics=dict(s.metrics), info=dict(s.info)
        )

    @staticmethod
    def _to_mjxcath(s: State) -> NavState:
        return NavState(data=s.data, obs=s.obs, reward=s.reward, done=s.done, metrics=s.metrics, info=s.info)
