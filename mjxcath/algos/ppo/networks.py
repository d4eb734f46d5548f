"""PPO's networks: the shared ``mjxcath.algos.networks`` policy and value modules behind brax's
``PPONetworks`` interface (so ``brax.training.agents.ppo.networks.make_inference_fn`` works on our params),
running normalisation of the float (vector) observation leaves, and the normaliser folded into the exported
policy."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from brax.training import distribution
from brax.training import networks as brax_networks
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as brax_ppo_networks
from flax import struct

from mjxcath.algos import networks as shared
from mjxcath.algos.networks import NetworkConfig
from mjxcath.algos.ppo.config import PPOConfig
from mjxcath.envs.base import Observation

Params = Any


def _is_float(x: Any) -> bool:
    return jnp.issubdtype(jnp.dtype(x.dtype), jnp.floating)


def float_part(obs: Observation) -> Any:
    """The part of an observation that gets running normalisation: a float (vector) observation itself, the
    float leaves ``{key: leaf}`` of a dict observation (images left out; possibly empty), or None (an image).
    Leaves may be arrays or ``jax.ShapeDtypeStruct`` s."""
    if isinstance(obs, Mapping):
        return {k: v for k, v in obs.items() if _is_float(v)}
    return obs if _is_float(obs) else None


def select_keys(obs: Observation, keys: tuple[str, ...]) -> Observation:
    """The keys of a dict observation a network reads (``NetworkConfig.obs_keys``; () = all)."""
    if keys and isinstance(obs, Mapping):
        return {k: obs[k] for k in keys}
    return obs


def normalize_obs(obs: Observation, normalizer: running_statistics.NestedMeanStd | None) -> Observation:
    """Normalise the float leaves of ``obs`` that ``normalizer`` covers (any leading batch dims); images and
    leaves it has no statistics of pass through unchanged."""
    if normalizer is None:
        return obs
    if isinstance(obs, Mapping):
        mean, std = normalizer.mean, normalizer.std
        return {k: (v - mean[k]) / std[k] if k in mean and _is_float(v) else v for k, v in obs.items()}
    if not _is_float(obs):
        return obs
    return running_statistics.normalize(obs, normalizer)


def init_normalizer(example_obs: Any) -> running_statistics.RunningStatisticsState:
    """Running statistics of ``float_part`` of an observation (``example_obs``: one unbatched observation,
    arrays or ``jax.ShapeDtypeStruct`` leaves): an array for a float vector observation, ``{key: array}`` for the
    float leaves of a dict one, an empty tree for a pure image."""
    part = float_part(example_obs)
    nest: Any = {} if part is None else jax.tree.map(lambda x: jnp.zeros(x.shape, jnp.float32), part)
    return running_statistics.init_state(nest)


@struct.dataclass
class PPOParams:
    """Learnable parameters: ``policy`` (``PolicyNetwork`` with ``2 * action_size`` outputs) and ``value``."""

    policy: Params
    value: Params


class PPOPolicyParams(NamedTuple):
    """Trained parameters in brax's order (``make_inference_fn`` takes ``(normalizer, policy, value)``)."""

    normalizer: running_statistics.RunningStatisticsState
    policy: Params
    value: Params


def make_networks(
    observation_shape: Any, action_size: int, config: PPOConfig, example_obs: Observation | None = None
) -> brax_ppo_networks.PPONetworks:
    """Policy and value networks (shared ``mjxcath.algos.networks`` modules) behind brax's interface.

    ``policy_network.apply(normalizer, params, obs) -> (..., 2 * action_size)`` logits ``[loc, std_raw]``
    of a tanh-squashed Gaussian (``brax.training.distribution.NormalTanhDistribution``:
    ``std = softplus(std_raw) + 1e-3``); its deterministic action is ``networks.deterministic_action`` of the
    logits, ``tanh(loc)``. ``value_network.apply(normalizer, params, obs) -> (...,)``. ``normalizer`` is the
    running statistics of the float leaves (``init_normalizer``); each network normalises only the keys of a
    dict observation it reads (``NetworkConfig.obs_keys``). ``example_obs``: ``networks.dummy_obs``.
    """
    dist = distribution.NormalTanhDistribution(event_size=action_size)
    # softplus(b) + min_std = init_noise_std where the head's kernel is ~0 (small init).
    std_bias = math.log(math.expm1(max(config.init_noise_std - 1e-3, 1e-4)))
    policy_module = shared.PolicyNetwork(config.policy_network, dist.param_size)
    value_module = shared.ValueNetwork(config.value_network)
    dummy = shared.dummy_obs(observation_shape, example_obs)

    def policy_init(key: jax.Array) -> Params:
        params = policy_module.init(key, dummy)
        head = params["params"]["head"]
        head["bias"] = head["bias"].at[action_size:].set(std_bias)
        return params

    policy_keys, value_keys = config.policy_network.obs_keys, config.value_network.obs_keys

    def policy_apply(normalizer: Any, params: Params, obs: Observation) -> jax.Array:
        return policy_module.apply(params, normalize_obs(select_keys(obs, policy_keys), normalizer))

    def value_apply(normalizer: Any, params: Params, obs: Observation) -> jax.Array:
        return value_module.apply(params, normalize_obs(select_keys(obs, value_keys), normalizer))

    return brax_ppo_networks.PPONetworks(
        policy_network=brax_networks.FeedForwardNetwork(init=policy_init, apply=policy_apply),
        value_network=brax_networks.FeedForwardNetwork(
            init=lambda key: value_module.init(key, dummy), apply=value_apply
        ),
        parametric_action_distribution=dist,
    )


def deterministic_action(
    networks: brax_ppo_networks.PPONetworks, normalizer: Any, policy_params: Params, obs: Observation
) -> jax.Array:
    """The policy's mode ``tanh(loc)`` on observations normalised by ``normalizer``: the shared
    ``networks.deterministic_action`` of the logits. ``obs (..., *obs_shape) -> (..., action_size)`` in [-1, 1]."""
    logits = networks.policy_network.apply(normalizer, policy_params, obs)
    return shared.deterministic_action(logits, networks.parametric_action_distribution.param_size // 2)


def fold_normalizer(
    policy_params: Params,
    normalizer: running_statistics.NestedMeanStd,
    network: NetworkConfig,
    example_obs: Any,
) -> Params:
    """Policy params with the normalisation ``(x - mean) / std`` of every float leaf the policy reads folded
    into the first layer that leaf feeds (its ``encoder/mlp_<key>/dense_0``, else its rows of the torso's
    ``dense_0`` or of the head).

    The result, applied to raw observations, equals the original on normalised ones (up to float rounding),
    so ``policy.npz`` and ``NumpyPolicy`` need no normaliser. ``example_obs``: one unbatched observation
    (arrays or ``jax.ShapeDtypeStruct`` leaves).
    """
    if isinstance(example_obs, Mapping):
        means, stds = normalizer.mean, normalizer.std
    elif _is_float(example_obs):
        means, stds = {shared.SINGLE_KEY: normalizer.mean}, {shared.SINGLE_KEY: normalizer.std}
    else:  # a pure image: nothing to fold
        return policy_params
    params = jax.tree.map(lambda x: x, policy_params)  # fresh containers, shared leaves
    p = params["params"]
    offset = 0  # where a leaf's features start in the torso's (or head's) input
    for key, leaf in shared.obs_leaves(example_obs, network.obs_keys).items():
        image = shared.is_image(leaf)
        width = network.cnn_dense if image else leaf.shape[-1]
        if not image and key in means:
            if network.state_hidden:
                layer, start = p["encoder"][f"mlp_{key}"]["dense_0"], 0
            else:
                layer, start = (p["torso"]["dense_0"] if network.hidden else p["head"]), offset
            mean = jnp.asarray(means[key], jnp.float32)
            std = jnp.asarray(stds[key], jnp.float32)
            rows = slice(start, start + width)
            w = layer["kernel"][rows]
            layer["bias"] = layer["bias"] - jnp.sum((mean / std)[:, None] * w, axis=0)
            layer["kernel"] = layer["kernel"].at[rows].set(w / std[:, None])
        offset += network.state_hidden[-1] if network.state_hidden and not image else width
    return params


def deterministic_policy_params(config: PPOConfig, params: PPOPolicyParams, example_obs: Any) -> Params:
    """``PolicyNetwork(config.policy_network, 2 * A)`` params acting on raw observations (normaliser folded
    in; unchanged when observation normalisation is off or the obs has no state part)."""
    if config.normalize_observations:
        return fold_normalizer(params.policy, params.normalizer, config.policy_network, example_obs)
    return params.policy
