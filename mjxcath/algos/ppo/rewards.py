"""Reward normalisation by a running estimate of the discounted return's standard deviation (the
``gym.wrappers.NormalizeReward`` that cleanrl's PPO uses), as a pure function of a small state pytree.

Per env, a discounted return accumulator ``g <- gamma * g + r`` takes each step's reward; the running mean and
variance of ``g`` over all envs and steps so far (Chan et al.'s parallel update, one batch of ``E`` values per
step, starting from gym's ``RunningMeanStd``: mean 0, variance 1, count 1e-4) give the reward the learner sees,
``r / sqrt(var + 1e-8)``; then ``g`` restarts at 0 where the episode ended. Rewards are scaled, not centred.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

#: gym's ``RunningMeanStd`` prior count and ``NormalizeReward`` epsilon.
PRIOR_COUNT = 1e-4
EPSILON = 1e-8


@struct.dataclass
class RewardNormState:
    """The normaliser's state: ``returns (E,)`` per env, and the running ``mean``, ``var``, ``count`` scalars
    of the returns seen."""

    returns: jax.Array
    mean: jax.Array
    var: jax.Array
    count: jax.Array


def init_reward_norm(num_envs: int) -> RewardNormState:
    """Zero returns, mean 0, variance 1, count ``PRIOR_COUNT``."""
    return RewardNormState(
        returns=jnp.zeros((num_envs,), jnp.float32),
        mean=jnp.zeros((), jnp.float32),
        var=jnp.ones((), jnp.float32),
        count=jnp.full((), PRIOR_COUNT, jnp.float32),
    )


def reward_std(state: RewardNormState) -> jax.Array:
    """``sqrt(var + EPSILON)``: what rewards are divided by (and values multiplied by to undo it)."""
    return jnp.sqrt(state.var + EPSILON)


def update_reward_norm(
    state: RewardNormState, reward: jax.Array, done: jax.Array, gamma: float
) -> tuple[RewardNormState, jax.Array]:
    """One env step of all envs. ``reward (E,), done (E,)`` -> ``(state, reward / sqrt(var + eps) (E,))``.

    The statistics include this step's returns before the reward is scaled (gym's order); ``done`` (any episode
    end: termination or time-out) restarts the accumulator afterwards.
    """
    returns = state.returns * gamma + reward.astype(jnp.float32)
    n = jnp.float32(returns.shape[0])
    batch_mean = jnp.mean(returns)
    batch_var = jnp.var(returns)
    delta = batch_mean - state.mean
    total = state.count + n
    mean = state.mean + delta * n / total
    m2 = state.var * state.count + batch_var * n + jnp.square(delta) * state.count * n / total
    new = RewardNormState(returns=returns, mean=mean, var=m2 / total, count=total)
    scaled = reward / reward_std(new)
    return new.replace(returns=returns * (1.0 - done.astype(jnp.float32))), scaled
