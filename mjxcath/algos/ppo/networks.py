"""PPO's networks: the shared ``mjxcath.algos.networks`` policy and value modules behind brax's
``PPONetworks`` interface (so ``brax.training.agents.ppo.networks.make_inference_fn`` works on our params),
running normalisation of state observations, and the normaliser folded into the exported policy."""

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


def state_part(obs: Observation) -> jax.Array | None:
    """The float vector part of an observation that gets running normalisation, or None (pure image)."""
    if isinstance(obs, Mapping):
        return obs.get("state")
    if jnp.issubdtype(obs.dtype, jnp.floating):
        return obs
    return None


def normalize_obs(obs: Observation, normalizer: running_statistics.NestedMeanStd | None) -> Observation:
    """Normalise the state part of ``obs`` (any leading batch dims); images pass through unchanged."""
    if normalizer is None or state_part(obs) is None:
        return obs
    if isinstance(obs, Mapping):
        return {**obs, "state": running_statistics.normalize(obs["state"], normalizer)}
    return running_statistics.normalize(obs, normalizer)


def init_normalizer(observation_shape: Any) -> running_statistics.RunningStatisticsState:
    """Running statistics of the state part; over an empty tree (nothing to normalise) for pure images."""
    if isinstance(observation_shape, Mapping):
        shape = observation_shape.get("state")
    else:
        shape = observation_shape if len(observation_shape) == 1 else None
    nest: Any = {} if shape is None else jnp.zeros(tuple(shape), jnp.float32)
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
    running statistics of the state part (see ``normalize_obs``). ``example_obs``: ``networks.dummy_obs``.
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

    def policy_apply(normalizer: Any, params: Params, obs: Observation) -> jax.Array:
        return policy_module.apply(params, normalize_obs(obs, normalizer))

    def value_apply(normalizer: Any, params: Params, obs: Observation) -> jax.Array:
        return value_module.apply(params, normalize_obs(obs, normalizer))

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
    """Policy params with the state normalisation ``(x - mean) / std`` folded into the first layer it feeds.

    The result, applied to raw observations, equals the original on normalised ones (up to float rounding),
    so ``policy.npz`` and ``NumpyPolicy`` need no normaliser. ``example_obs``: one unbatched observation
    (arrays or ``jax.ShapeDtypeStruct`` leaves).
    """
    leaves = shared.obs_leaves(example_obs)
    state_key = "state" if isinstance(example_obs, Mapping) else shared.SINGLE_KEY
    if state_key not in leaves or shared.is_image(leaves[state_key]):
        return policy_params
    mean = jnp.asarray(normalizer.mean, jnp.float32)
    std = jnp.asarray(normalizer.std, jnp.float32)
    params = jax.tree.map(lambda x: x, policy_params)  # fresh containers, shared leaves
    p = params["params"]
    if network.state_hidden:
        layer, offset = p["encoder"][f"mlp_{state_key}"]["dense_0"], 0
    else:
        layer = p["torso"]["dense_0"] if network.hidden else p["head"]
        offset = 0
        for key, leaf in leaves.items():
            if key == state_key:
                break
            offset += network.cnn_dense if shared.is_image(leaf) else leaf.shape[-1]
    rows = slice(offset, offset + mean.shape[0])
    kernel = layer["kernel"]
    w = kernel[rows]
    layer["bias"] = layer["bias"] - jnp.sum((mean / std)[:, None] * w, axis=0)
    layer["kernel"] = kernel.at[rows].set(w / std[:, None])
    return params


def deterministic_policy_params(config: PPOConfig, params: PPOPolicyParams, example_obs: Any) -> Params:
    """``PolicyNetwork(config.policy_network, 2 * A)`` params acting on raw observations (normaliser folded
    in; unchanged when observation normalisation is off or the obs has no state part)."""
    if config.normalize_observations:
        return fold_normalizer(params.policy, params.normalizer, config.policy_network, example_obs)
    return params.policy
