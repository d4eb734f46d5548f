"""Gymnasium adapters of the navigation env: ``CathNavVectorEnv`` (a ``gymnasium.vector.VectorEnv``: the whole
batch in one jitted call, on the accelerator with MuJoCo Warp or on MuJoCo C through the CPU backend) and
``CathNavEnv`` (a ``gymnasium.Env``: one env). NumPy at the boundary; spaces declared; ``render()`` gives the
top view.

    from mjxcath.adapters.gymnasium import CathNavEnv, CathNavVectorEnv
    env = CathNavEnv(phantom="arch2", obs_type="state", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    envs = CathNavVectorEnv(64, phantom="arch2")                      # auto-resets in the same step

Keyword arguments are ``NavConfig`` fields (or ``config=NavConfig(...)``); ``training=True`` gives the training
env (its shorter episode cap and staggered starts). Episodes end by ``terminated`` (the head reached the target)
or ``truncated`` (the episode cap, or a diverged simulation: the env resets it). The vector env resets an ended
env within the same ``step`` (gymnasium's ``AutoresetMode.SAME_STEP``): the observation returned is the new
episode's first, the ended episode's last is in ``infos["final_obs"]`` (valid where ``infos["_final_obs"]``).
``infos`` holds the env's per-step metrics (``distance``, ``wall_force``, ``success``, ``reward/eq1``, ...).
Needs the ``gymnasium`` extra (``pip install 'mjxcath[gymnasium]'``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxcath.envs.navigation import CatheterNavigation, NavConfig
from mjxcath.extras import require

gym = require("gymnasium", "mjxcath.adapters.gymnasium")
spaces = require("gymnasium.spaces", "mjxcath.adapters.gymnasium")
AutoresetMode = require("gymnasium.vector", "mjxcath.adapters.gymnasium").AutoresetMode


def observation_space(env: CatheterNavigation) -> spaces.Space:
    """The gymnasium space of one observation of ``env``: pixels uint8 in [0, 255], the rest float32."""

    def leaf(key: str, shape: tuple[int, ...]) -> spaces.Box:
        if key == "pixels":
            return spaces.Box(0, 255, shape, np.uint8)
        return spaces.Box(-np.inf, np.inf, shape, np.float32)

    shape = env.observation_shape
    if isinstance(shape, dict):
        return spaces.Dict({k: leaf(k, tuple(s)) for k, s in shape.items()})
    return leaf("pixels" if env.config.obs_type == "pixels" else "state", tuple(shape))


def _config(config: NavConfig | None, num_envs: int, overrides: dict[str, Any]) -> NavConfig:
    base = config if config is not None else NavConfig()
    return dataclasses.replace(base, **overrides, num_envs=num_envs)


def _to_numpy(tree: Any) -> Any:
    return jax.tree.map(np.asarray, jax.device_get(tree))


class _TopView:
    """The top view of any env state (state-observation envs too): (H, W, 3) uint8 frames."""

    def __init__(self, env: CatheterNavigation) -> None:
        self._renderer = env.top_view_renderer()
        target = env.target_pos

        def frame(data: Any) -> jax.Array:
            ro = env.physics.readout(data)
            img = self._renderer.draw(
                self._renderer.capsule_state(ro.cath_pos, ro.cath_axis), target_pos=target
            )
            return jnp.repeat(img[..., None], 3, axis=-1)

        self.frames = jax.jit(jax.vmap(frame))


class CathNavVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` navigation envs stepped together in one jitted call (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": ["rgb_array"]}

    def __init__(
        self,
        num_envs: int = 8,
        *,
        config: NavConfig | None = None,
        training: bool = False,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.env = CatheterNavigation(_config(config, num_envs, overrides), training=training)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = observation_space(self.env)
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.env.action_size,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.env.dt)}
        self._reset = jax.jit(jax.vmap(self.env.reset))
        self._step = jax.jit(jax.vmap(self.env.step))
        self._view: _TopView | None = None
        self._state = None
        self._rng = jax.random.PRNGKey(0)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """New episodes in every env (``seed``: one int for the batch, or one per env)."""
        super().reset(seed=seed if isinstance(seed, int) else None)
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed: one int or {self.num_envs} of them, got {len(seed)}")
            keys = jnp.stack([jax.random.PRNGKey(s) for s in seed])
        else:
            if seed is not None:
                self._rng = jax.random.PRNGKey(seed)
            self._rng, k = jax.random.split(self._rng)
            keys = jax.random.split(k, self.num_envs)
        self._state = self._reset(keys)
        return _to_numpy(self._state.obs), {}

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control step of every env; ended envs are reset within it (``AutoresetMode.SAME_STEP``)."""
        if self._state is None:
            raise RuntimeError("CathNavVectorEnv.step before reset(): call reset() first")
        actions = np.asarray(actions, np.float32)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {actions.shape}")
        self._state = self._step(self._state, jnp.asarray(actions))
        s = _to_numpy(
            {
                "obs": self._state.obs,
                "reward": self._state.reward,
                "done": self._state.done,
                "terminated": self._state.info["terminated"],
                "final_obs": self._state.info["final_obs"],
                "metrics": self._state.metrics,
            }
        )
        done = s["done"] > 0
        terminated = (s["terminated"] > 0) & done
        truncated = done & ~terminated
        ones = np.ones(self.num_envs, bool)
        infos: dict[str, Any] = {}
        for k, v in s["metrics"].items():
            infos[k], infos[f"_{k}"] = v, ones
        if done.any():
            infos["final_obs"], infos["_final_obs"] = s["final_obs"], done
        return s["obs"], s["reward"].astype(np.float64), terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """The top view of every env, (H, W, 3) uint8 each (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            gym.logger.warn("CathNavVectorEnv.render() without a render_mode: pass render_mode='rgb_array'")
            return None
        if self._state is None:
            raise RuntimeError("CathNavVectorEnv.render before reset(): call reset() first")
        if self._view is None:
            self._view = _TopView(self.env)
        return tuple(np.asarray(self._view.frames(self._state.data)))


class CathNavEnv(gym.Env):
    """One navigation env as a ``gymnasium.Env`` (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        *,
        config: NavConfig | None = None,
        training: bool = False,
        render_mode: str | None = None,
        **overrides: Any,
    ) -> None:
        self._vec = CathNavVectorEnv(
            1, config=config, training=training, render_mode=render_mode, **overrides
        )
        self.env = self._vec.env
        self.render_mode = render_mode
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self.metadata = {**self.metadata, "render_fps": self._vec.metadata["render_fps"]}
        self._pending_reset = False  # the last step ended an episode (the batch already reset it)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        """A new episode (deterministic for a ``seed``)."""
        super().reset(seed=seed)
        obs, info = self._vec.reset(seed=seed)
        self._pending_reset = False
        return jax.tree.map(lambda x: x[0], obs), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """One control step; once ``terminated`` or ``truncated``, call ``reset()``."""
        if self._pending_reset:
            raise RuntimeError("CathNavEnv.step after the episode ended: call reset() first")
        action = np.asarray(action, np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        obs, reward, terminated, truncated, infos = self._vec.step(action[None])
        info = {k: v[0] for k, v in infos.items() if not k.startswith("_") and k != "final_obs"}
        if terminated[0] or truncated[0]:
            obs = infos["final_obs"]
            self._pending_reset = True
        return (
            jax.tree.map(lambda x: x[0], obs),
            float(reward[0]),
            bool(terminated[0]),
            bool(truncated[0]),
            info,
        )

    def render(self) -> np.ndarray | None:
        """The top view, (H, W, 3) uint8 (``render_mode="rgb_array"``)."""
        frames = self._vec.render()
        return None if frames is None else frames[0]
