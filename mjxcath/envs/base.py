"""The small environment contract every mjxcath env follows.

The shape is brax's / mujoco_playground's: a pure ``reset(rng) -> State`` and ``step(state, action) -> State``
over a pytree, so the functions can be ``jit``-ed and ``vmap``-ed across thousands of environments and driven by
brax-style training code without mjxcath depending on brax's internals.
"""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

Observation = jax.Array | dict[str, jax.Array]


@struct.dataclass
class State:
    """One environment's state (add a leading batch axis for a vectorised env).

    Attributes:
      data: physics state (``mjx.Data``); ``None`` for probe envs without physics.
      obs: observation after this step (after an auto-reset, the first observation of the new episode).
      reward: reward of the transition that led here, float32 scalar.
      done: 1.0 if the episode ended with this transition (termination or truncation), else 0.0.
      metrics: per-step diagnostics, float32 scalars, e.g. ``reward/<term>``, ``wall_force``.
      info: bookkeeping: ``rng``, ``steps`` (in the episode), ``truncation`` (1.0 on a time-out),
        ``terminated`` (1.0 on success/failure), ``final_obs`` (observation before an auto-reset, needed
        to bootstrap on truncation).
    """

    data: Any
    obs: Observation
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


class Env:
    """Base class: pure, jittable reset/step. Subclasses precompute everything in ``__init__``."""

    def reset(self, rng: jax.Array) -> State:
        """Start an episode from a PRNG key; deterministic for a key."""
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        """Advance one control step; auto-resets ended episodes."""
        raise NotImplementedError

    def applied_action(self, action: jax.Array) -> jax.Array:
        """The action ``step`` applies for ``action`` (one env's, ``(A,)``): what a learner should record as taken.
        The base env applies it as given; envs that sanitise actions (zero non-finite entries, clip to [-1, 1])
        override this and use it in ``step``."""
        return action

    @property
    def action_size(self) -> int:
        """Length of the (continuous, [-1, 1]) action vector."""
        raise NotImplementedError

    @property
    def observation_shape(self) -> Any:
        """Shape of one observation: a tuple, or a dict of tuples for dict observations."""
        raise NotImplementedError

    @property
    def dt(self) -> float:
        """Seconds of simulated time per control step."""
        raise NotImplementedError
