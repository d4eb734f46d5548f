"""Policies for evaluation: a ``policy.npz`` (``mjxcath.policy_file``) rebuilt as a JAX function.

``load_policy(npz)`` gives the deterministic action (the paper's evaluation), or with ``mode="sampled"`` a draw
from a PPO policy's tanh-Gaussian, as the policy acted while it trained.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, deterministic_action
from mjxcath.policy_file import (
    PolicyFileError,
    has_distribution,
    obs_type_of,
    read_meta,
    read_policy,
    unflatten_params,
)

__all__ = [
    "POLICY_MODES",
    "PolicyApply",
    "has_distribution",
    "load_policy",
    "obs_type_of",
    "read_meta",
    "sample_tanh_normal",
    "tanh_normal_std",
]

PyTree = Any
#: ``policy_apply(params, obs (E, ...), key) -> actions (E, A)`` in [-1, 1]; ``key`` is a fresh PRNG key per
#: step (deterministic policies ignore it).
PolicyApply = Callable[[PyTree, PyTree, jax.Array], jax.Array]
#: ``load_policy`` modes: the deterministic action, or a sample of the policy's action distribution.
POLICY_MODES = ("deterministic", "sampled")


def tanh_normal_std(policy_out: Any, action_size: int) -> Any:
    """The std ``softplus(std_raw) + 1e-3`` of PPO's pre-tanh Gaussian, from ``policy_out = [loc, std_raw]``:
    brax's ``NormalTanhDistribution(action_size).create_dist``, as ``sample_tanh_normal`` draws. ``(..., 2A) ->
    (..., A)``."""
    from brax.training.distribution import NormalTanhDistribution

    return NormalTanhDistribution(event_size=action_size).create_dist(policy_out).scale


def sample_tanh_normal(policy_out: jax.Array, action_size: int, key: jax.Array) -> jax.Array:
    """``tanh(loc + std * N(0, 1))`` with ``std = softplus(std_raw) + 1e-3``, ``policy_out = [loc, std_raw]``:
    brax's ``NormalTanhDistribution(action_size).sample``, the distribution PPO trains with
    (``mjxcath.algos.ppo``). ``(E, 2A) -> (E, A)``."""
    from brax.training.distribution import NormalTanhDistribution

    return NormalTanhDistribution(event_size=action_size).sample(policy_out, key)


def load_policy(path: str, mode: str = "deterministic") -> tuple[PolicyApply, PyTree, dict[str, Any]]:
    """Rebuild the JAX policy of a ``policy.npz`` (``mjxcath-policy-v1``).

    Args:
      path: the exported policy.
      mode: ``"deterministic"``: ``tanh(PolicyNetwork(obs)[..., :A])``, the function ``NumpyPolicy`` computes;
        ``"sampled"``: ``sample_tanh_normal`` of the output (a PPO policy only: ``has_distribution``).
    Returns:
      ``(policy_apply, params, meta)`` with ``policy_apply(params, obs (E, ...), key=None) -> (E, A)``
      (``key`` is required when sampled).
    """
    if mode not in POLICY_MODES:
        raise ValueError(f"load_policy: mode must be one of {POLICY_MODES}, got {mode!r}")
    meta, flat = read_policy(path)
    if mode == "sampled" and not has_distribution(meta):
        raise ValueError(
            f"{path}: a deterministic actor (output_size {meta['output_size']} == action_size "
            f"{meta['action_size']}, e.g. DDPG's) has no action distribution to sample; sampled evaluation "
            "needs a PPO policy (output [loc, std_raw], output_size == 2 * action_size)"
        )
    try:
        net_kw = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["network"].items()}
        network = PolicyNetwork(NetworkConfig(**net_kw), int(meta["output_size"]))
        action_size = int(meta["action_size"])
    except (AttributeError, TypeError, ValueError) as exc:
        raise PolicyFileError(f"{path}: its network record does not make a PolicyNetwork: {exc}") from None

    if mode == "sampled":

        def policy_apply(params: PyTree, obs: PyTree, key: jax.Array | None = None) -> jax.Array:
            if key is None:
                raise ValueError("a sampled policy needs a PRNG key")
            return sample_tanh_normal(network.apply(params, obs), action_size, key)

    else:

        def policy_apply(params: PyTree, obs: PyTree, key: jax.Array | None = None) -> jax.Array:
            del key  # deterministic
            return deterministic_action(network.apply(params, obs), action_size)

    return policy_apply, jax.tree.map(jnp.asarray, unflatten_params(flat)), meta
