"""DDPG's losses (critic TD error, deterministic policy gradient), TD3's target (clipped double Q with target
policy smoothing) and the Polyak target update."""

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
    """Mean squared TD error of every critic head ``mean((Q_h(s, a) - y)^2)``, ``y = stop_grad(ret + discount *
    next_q)``.

    Args:
      critic_params: online critic params.
      obs: observations ``(B, ...)``; action: ``(B, A)``.
      ret: (n-step) discounted reward sum ``(B,)``; discount: ``gamma^m * (1 - terminated)`` ``(B,)``.
      next_q: the target value at ``s'`` (``target_value``) ``(B,)``.
      q_fn: ``q_fn(params, obs (B, ...), action (B, A)) -> (B, H)``.
    Returns:
      ``(loss (), {"q": mean Q of the first head (), "target_q": mean y ()})``.
    """
    target = jax.lax.stop_gradient(ret + discount * next_q)
    q = q_fn(critic_params, obs, action)
    return jnp.mean((q - target[:, None]) ** 2), {"q": q[:, 0].mean(), "target_q": target.mean()}


def target_value(
    next_q_fn: Callable[[jax.Array], jax.Array],
    next_action: jax.Array,
    key: jax.Array,
    noise: float = 0.0,
    noise_clip: float = 0.5,
) -> jax.Array:
    """TD3's target ``min_h Q'_h(s', clip(pi'(s') + clip(N(0, noise), -noise_clip, noise_clip), -1, 1))``;
    with one head and ``noise=0``, DDPG's ``Q'(s', pi'(s'))``.

    Args:
      next_q_fn: ``action (B, A) -> Q'(s', action) (B, H)``.
      next_action: the target policy's action at ``s'`` ``(B, A)``.
      key: PRNG key of the smoothing noise.
    Returns:
      ``(B,)``.
    """
    if noise > 0:
        eps = jnp.clip(noise * jax.random.normal(key, next_action.shape), -noise_clip, noise_clip)
        next_action = jnp.clip(next_action + eps, -1.0, 1.0)
    return next_q_fn(next_action).min(axis=-1)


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
      q_fn: ``q_fn(critic_params, obs (B, ...), action (B, A)) -> (B, H)``; the first head is maximised.
      preact_penalty: coefficient of the pre-tanh penalty (0 = plain DDPG).
    Returns:
      ``(loss (), {"preact_abs": mean |u| (), "saturated": share of |u| > 3, where tanh' < 0.01 ()})``.
    """
    u = preact_fn(actor_params, obs)
    loss = -jnp.mean(q_fn(critic_params, obs, jnp.tanh(u))[:, 0])
    if preact_penalty:
        loss = loss + preact_penalty * jnp.mean(jnp.sum(u**2, axis=-1))
    u = jax.lax.stop_gradient(u)
    return loss, {"preact_abs": jnp.mean(jnp.abs(u)), "saturated": jnp.mean(jnp.abs(u) > SATURATED_PREACT)}


def polyak(target: PyTree, online: PyTree, tau: float) -> PyTree:
    """``(1 - tau) * target + tau * online`` leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
