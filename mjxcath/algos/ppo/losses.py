"""PPO's losses: generalised advantage estimation with truncation bootstrapping and the clipped surrogate."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from brax.training.agents.ppo import networks as brax_ppo_networks
from flax import struct

from mjxcath.algos.ppo.config import PPOConfig
from mjxcath.algos.ppo.networks import PPOParams
from mjxcath.envs.base import Observation, State

Metrics = dict[str, jax.Array]


def termination_of(state: State) -> jax.Array:
    """1.0 where an episode ended by termination (no bootstrap); time-outs are not terminations."""
    if "terminated" in state.info:
        return state.info["terminated"].astype(jnp.float32) * state.done
    return state.done * (1.0 - state.info["truncation"].astype(jnp.float32))


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    termination: jax.Array,
    done: jax.Array,
    discount: float,
    lambda_: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation with truncation bootstrapping.

    All inputs are ``[T, B]``. ``next_values[t]`` is the value of the true next observation of transition
    ``t`` (``V(final_obs)`` when ``done[t]``), so a truncated step bootstraps on the ended episode's last
    observation; a terminated step does not (``termination[t] = 1``); ``done[t]`` cuts the recursion:

        delta_t = r_t + discount * (1 - termination_t) * next_values_t - values_t
        A_t = delta_t + discount * lambda_ * (1 - done_t) * A_{t+1},   A_T = 0.

    Returns:
      ``(advantages, returns)``, both ``[T, B]``, with ``returns = advantages + values``.
    """
    deltas = rewards + discount * (1.0 - termination) * next_values - values

    def backward(acc: jax.Array, x: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        delta, d = x
        acc = delta + discount * lambda_ * (1.0 - d) * acc
        return acc, acc

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(values[0]), (deltas, done), reverse=True)
    advantages = jax.lax.stop_gradient(advantages)
    return advantages, jax.lax.stop_gradient(advantages + values)


@struct.dataclass
class Batch:
    """Transitions for the update; leading dims ``[N]`` (flattened) or ``[T, B]``."""

    obs: Observation
    raw_action: jax.Array
    log_prob: jax.Array
    advantages: jax.Array
    returns: jax.Array


def compute_loss(
    params: PPOParams,
    normalizer: Any,
    batch: Batch,
    rng: jax.Array,
    networks: brax_ppo_networks.PPONetworks,
    config: PPOConfig,
) -> tuple[jax.Array, Metrics]:
    """Clipped-surrogate PPO loss on a minibatch (leading dim ``[M]``); returns ``(loss, metrics)``."""
    dist = networks.parametric_action_distribution
    logits = networks.policy_network.apply(normalizer, params.policy, batch.obs)
    values = networks.value_network.apply(normalizer, params.value, batch.obs)
    log_prob = dist.log_prob(logits, batch.raw_action)
    advantages = batch.advantages
    if config.normalize_advantage:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    ratio = jnp.exp(log_prob - batch.log_prob)
    clipped = jnp.clip(ratio, 1.0 - config.clipping_epsilon, 1.0 + config.clipping_epsilon)
    policy_loss = -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))
    v_loss = 0.5 * config.vf_coefficient * jnp.mean(jnp.square(batch.returns - values))
    entropy = jnp.mean(dist.entropy(logits, rng))
    entropy_loss = -config.entropy_cost * entropy
    total = policy_loss + v_loss + entropy_loss
    return total, {
        "total_loss": total,
        "policy_loss": policy_loss,
        "v_loss": v_loss,
        "entropy_loss": entropy_loss,
        "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - (log_prob - batch.log_prob)),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > config.clipping_epsilon).astype(jnp.float32)),
        "policy_std": jnp.mean(dist.create_dist(logits).scale),
    }


# -------------------------------------------------------------------------------------------------------
# Training state and one jitted iteration
