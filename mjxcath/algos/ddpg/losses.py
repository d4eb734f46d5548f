"""DDPG's losses (critic TD error, deterministic policy gradient) and the Polyak target update."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

PyTree = Any
SATURATED_PREACT = 3.0
"""|pre-tanh| above which an actor output counts as saturated (tanh'(3) = 0.0099): ``train/saturated`` and
``scripts/inspect_policy.py``."""


def compute_critic_loss(
    critic_params: PyTree,
    obs: PyTree,
    action: jax.Array,
    ret: jax.Array,
    discount: jax.Array,
    next_q: jax.Array,
    q_fn: Callable[[PyTree, PyTree, jax.Array], jax.Array],
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Mean squared TD error ``mean((Q(s, a) - y)^2)``, ``y = stop_grad(ret + discount * next_q)``.

    Args:
      critic_params: online critic params.
      obs: observations ``(B, ...)``; action: ``(B, A)``.
      ret: (n-step) discounted reward sum ``(B,)``; discount: ``gamma^m * (1 - terminated)`` ``(B,)``.
      next_q: ``Q_target(s', pi_target(s'))`` ``(B,)``.
      q_fn: ``q_fn(params, obs (B, ...), action (B, A)) -> (B,)``.
    Returns:
      ``(loss (), {"q": mean Q (), "target_q": mean y ()})``.
    """
    target = jax.lax.stop_gradient(ret + discount * next_q)
    q = q_fn(critic_params, obs, action)
    return jnp.mean((q - target) ** 2), {"q": q.mean(), "target_q": target.mean()}


def compute_actor_loss(
    actor_params: PyTree,
    critic_params: PyTree,
    obs: PyTree,
    preact_fn: Callable[[PyTree, PyTree], jax.Array],
    q_fn: Callable[[PyTree, PyTree, jax.Array], jax.Array],
    preact_penalty: float = 0.0,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Deterministic policy-gradient loss ``-mean(Q(s, tanh(u))) + preact_penalty * mean(sum(u^2))``, ``u`` the
    actor's pre-tanh output (gradient w.r.t. the actor only).

    Args:
      actor_params, critic_params: params; obs: ``(B, ...)``.
      preact_fn: ``preact_fn(actor_params, obs (B, ...)) -> u (B, A)``; actions are ``tanh(u)``.
      q_fn: ``q_fn(critic_params, obs (B, ...), action (B, A)) -> (B,)``.
      preact_penalty: coefficient of the pre-tanh penalty (0 = plain DDPG).
    Returns:
      ``(loss (), {"preact_abs": mean |u| (), "saturated": share of |u| > 3, where tanh' < 0.01 ()})``.
    """
    u = preact_fn(actor_params, obs)
    loss = -jnp.mean(q_fn(critic_params, obs, jnp.tanh(u)))
    if preact_penalty:
        loss = loss + preact_penalty * jnp.mean(jnp.sum(u**2, axis=-1))
    u = jax.lax.stop_gradient(u)
    return loss, {"preact_abs": jnp.mean(jnp.abs(u)), "saturated": jnp.mean(jnp.abs(u) > SATURATED_PREACT)}


def polyak(target: PyTree, online: PyTree, tau: float) -> PyTree:
    """``(1 - tau) * target + tau * online`` leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
