"""Probe environments with known answers, for testing learners (they follow ``mjxcath.envs.base``).

* ``BanditEnv``: obs = context c ~ U[-1, 1]^2 (float32 (2,)); action a in [-1, 1]^2; reward -|a - a*(c)|^2
  with the known optimum a*(c) = 0.5 c + (0.3, -0.2); every episode ends after 1 step (termination).
* ``PointMassEnv``: obs = (position p, goal g), float32 (4,); action a in [-1, 1]^2 moves p += 0.1 a, clipped
  to the box [-1, 1]^2; reward -|p - g| per step and +10 on success (|p - g| <= 0.1, termination);
  truncation after ``episode_length`` steps.
* ``ImageProbeEnv``: the point mass with the goal fixed at 0, observed as a uint8 (size, size, 1) image of a
  dot at p (``obs_type="pixels"``) or ``{"pixels": image, "state": p}`` (``obs_type="dict"``).

``ImageProbeEnv`` also provides ``info["render_state"]`` (float16 (2,) dot position),
``info["final_render_state"]`` and a pure ``render_from_state(render_state) -> uint8 (size, size, 1)``,
the interface the compact-pixel replay uses. Metrics: ``success``, ``distance``; the point-mass envs also
report ``wall_force`` / ``max_contact_force`` (the part of the commanded motion removed by the box walls).
All envs auto-reset inside ``step``; ``info["final_obs"]`` holds the last observation of an ended episode.
Their base ``ProbeEnv`` (no physics, ``dt`` 0.01 s) takes the action size and observation shape from class
attributes, for tests' own probes too.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjxcath.envs.base import Env, Observation, State

BANDIT_SLOPE = 0.5
BANDIT_OFFSET = (0.3, -0.2)


def _where(mask: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)


class ProbeEnv(Env):
    """Base of the probe envs: no physics, 0.01 s per step, the action size and observation shape of the class
    attributes ``ACTION_SIZE`` and ``OBSERVATION_SHAPE``."""

    ACTION_SIZE: int = 2
    OBSERVATION_SHAPE: tuple[int, ...] = (2,)

    @property
    def action_size(self) -> int:
        return self.ACTION_SIZE

    @property
    def observation_shape(self) -> tuple[int, ...] | dict[str, tuple[int, ...]]:
        return self.OBSERVATION_SHAPE

    @property
    def dt(self) -> float:
        return 0.01


class BanditEnv(ProbeEnv):
    """One-step contextual continuous bandit with optimum ``a*(c) = 0.5 c + (0.3, -0.2)``."""

    def optimal_action(self, obs: jax.Array) -> jax.Array:
        """a*(c) for contexts ``(..., 2)``."""
        return BANDIT_SLOPE * obs + jnp.asarray(BANDIT_OFFSET, jnp.float32)

    def _context(self, rng: jax.Array) -> jax.Array:
        return jax.random.uniform(rng, (2,), jnp.float32, -1.0, 1.0)

    def reset(self, rng: jax.Array) -> State:
        """A fresh context."""
        rng, key = jax.random.split(rng)
        obs = self._context(key)
        zero = jnp.zeros((), jnp.float32)
        info = {"rng": rng, "steps": zero, "truncation": zero, "terminated": zero, "final_obs": obs}
        return State(None, obs, zero, zero, {"success": zero, "distance": zero}, info)

    def step(self, state: State, action: jax.Array) -> State:
        """Reward the action, end the episode, draw the next context."""
        dist = jnp.linalg.norm(action - self.optimal_action(state.obs))
        rng, key = jax.random.split(state.info["rng"])
        one = jnp.ones((), jnp.float32)
        info = {
            "rng": rng,
            "steps": jnp.zeros((), jnp.float32),
            "truncation": jnp.zeros((), jnp.float32),
            "terminated": one,
            "final_obs": state.obs,
        }
        metrics = {"success": (dist < 0.1).astype(jnp.float32), "distance": dist}
        return State(None, self._context(key), -(dist**2), one, metrics, info)


class PointMassEnv(ProbeEnv):
    """Reach a random goal in the box [-1, 1]^2 with velocity actions (reward shaped like the paper's)."""

    OBSERVATION_SHAPE = (4,)

    def __init__(
        self,
        episode_length: int = 30,
        speed: float = 0.1,
        success_radius: float = 0.1,
        fixed_goal: bool = False,
    ) -> None:
        self.episode_length = episode_length
        self.speed = speed
        self.success_radius = success_radius
        self.fixed_goal = fixed_goal

    def _obs(self, pos: jax.Array, goal: jax.Array) -> Observation:
        return jnp.concatenate([pos, goal])

    def _sample(self, rng: jax.Array) -> tuple[jax.Array, jax.Array]:
        kp, kg = jax.random.split(rng)
        pos = jax.random.uniform(kp, (2,), jnp.float32, -0.9, 0.9)
        goal = (
            jnp.zeros((2,), jnp.float32)
            if self.fixed_goal
            else jax.random.uniform(kg, (2,), jnp.float32, -0.6, 0.6)
        )
        return pos, goal

    def _extra_info(self, pos: jax.Array) -> dict[str, jax.Array]:
        return {}

    def reset(self, rng: jax.Array) -> State:
        """Random start and goal."""
        rng, key = jax.random.split(rng)
        pos, goal = self._sample(key)
        obs = self._obs(pos, goal)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "rng": rng,
            "steps": zero,
            "truncation": zero,
            "terminated": zero,
            "final_obs": obs,
            "pos": pos,
            "goal": goal,
            **self._extra_info(pos),
        }
        for k, v in self._extra_info(pos).items():
            info["final_" + k] = v
        metrics = {k: zero for k in ("success", "distance", "wall_force", "max_contact_force")}
        return State(None, obs, zero, zero, metrics, info)

    def applied_action(self, action: jax.Array) -> jax.Array:
        """The action a step applies: clipped to [-1, 1]."""
        return jnp.clip(action, -1.0, 1.0)

    def step(self, state: State, action: jax.Array) -> State:
        """Move, reward, end on success or time-out, auto-reset."""
        info = state.info
        wanted = info["pos"] + self.speed * self.applied_action(action)
        pos = jnp.clip(wanted, -1.0, 1.0)
        push = jnp.linalg.norm(wanted - pos)
        dist = jnp.linalg.norm(pos - info["goal"])
        success = (dist <= self.success_radius).astype(jnp.float32)
        steps = info["steps"] + 1.0
        truncation = (steps >= self.episode_length).astype(jnp.float32) * (1.0 - success)
        done = jnp.maximum(success, truncation)
        reward = jnp.where(success > 0, 10.0, -dist)
        obs = self._obs(pos, info["goal"])
        extra = self._extra_info(pos)

        rng, key = jax.random.split(info["rng"])
        new_pos, new_goal = self._sample(key)
        new_extra = self._extra_info(new_pos)
        ended = done > 0
        new_info = {
            "rng": rng,
            "steps": jnp.where(ended, 0.0, steps),
            "truncation": truncation,
            "terminated": success,
            "final_obs": obs,
            "pos": jnp.where(ended, new_pos, pos),
            "goal": jnp.where(ended, new_goal, info["goal"]),
        }
        for k in extra:
            new_info[k] = _where(ended, new_extra[k], extra[k])
            new_info["final_" + k] = extra[k]
        metrics = {"success": success, "distance": dist, "wall_force": push, "max_contact_force": push}
        next_obs = _where(ended, self._obs(new_info["pos"], new_info["goal"]), obs)
        return State(None, next_obs, reward, done, metrics, new_info)


class ImageProbeEnv(PointMassEnv):
    """Point mass with a fixed goal at the origin, observed as a ``size x size`` greyscale image of a dot.

    ``obs_type``: ``"pixels"`` (uint8 image) or ``"dict"`` (``{"pixels": image, "state": position}``).
    """

    def __init__(
        self,
        size: int = 36,
        obs_type: str = "pixels",
        episode_length: int = 30,
        dot_sigma: float = 0.12,
    ) -> None:
        super().__init__(episode_length=episode_length, fixed_goal=True)
        if obs_type not in ("pixels", "dict"):
            raise ValueError(f"obs_type must be 'pixels' or 'dict', got {obs_type!r}")
        self.size = size
        self.obs_type = obs_type
        self.dot_sigma = dot_sigma
        centres = (jnp.arange(size, dtype=jnp.float32) + 0.5) / size * 2.0 - 1.0
        self._gx, self._gy = jnp.meshgrid(centres, -centres)  # image right = +x, up = +y

    def render_from_state(self, render_state: jax.Array) -> jax.Array:
        """Image of the dot at ``render_state`` (float16 (2,) position). -> uint8 (size, size, 1)."""
        p = render_state.astype(jnp.float32)
        d2 = (self._gx - p[0]) ** 2 + (self._gy - p[1]) ** 2
        img = 255.0 * jnp.exp(-0.5 * d2 / self.dot_sigma**2)
        return jnp.round(img).astype(jnp.uint8)[..., None]

    def _extra_info(self, pos: jax.Array) -> dict[str, jax.Array]:
        return {"render_state": pos.astype(jnp.float16)}

    def _obs(self, pos: jax.Array, goal: jax.Array) -> Observation:
        img = self.render_from_state(pos.astype(jnp.float16))
        if self.obs_type == "dict":
            return {"pixels": img, "state": pos}
        return img

    @property
    def observation_shape(self) -> tuple[int, ...] | dict[str, tuple[int, ...]]:
        img = (self.size, self.size, 1)
        return {"pixels": img, "state": (2,)} if self.obs_type == "dict" else img


PROBE_ENVS: dict[str, type[Env]] = {
    "bandit": BanditEnv,
    "pointmass": PointMassEnv,
    "imageprobe": ImageProbeEnv,
}


def make_probe(name: str, **kwargs: object) -> Env:
    """A probe env by name (``bandit``, ``pointmass``, ``imageprobe``)."""
    if name not in PROBE_ENVS:
        raise ValueError(f"unknown probe env {name!r}; available: {sorted(PROBE_ENVS)}")
    return PROBE_ENVS[name](**kwargs)  # type: ignore[arg-type]
