"""DDPG's networks: a deterministic tanh actor (``PolicyNetwork``) and one or two Q critics (TD3's twins), the
actor optionally on the first critic's encoder."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax

from mjxcath.algos.ddpg.config import DDPGConfig
from mjxcath.algos.networks import CriticEnsemble, PolicyNetwork, deterministic_action

PyTree = Any


@dataclasses.dataclass(frozen=True, eq=False)
class Networks:
    """The DDPG networks and their apply functions (built once per env/config)."""

    actor: PolicyNetwork
    critic: CriticEnsemble
    action_size: int
    shared_encoder: bool

    def actor_full_params(self, actor_params: PyTree, critic_params: PyTree) -> PyTree:
        """PolicyNetwork params; a shared encoder is taken from the first critic (gradient stopped)."""
        if not self.shared_encoder or "encoder" not in critic_params["params"]["q_0"]:
            return actor_params  # separate encoders, or a parameter-free (identity) encoder
        enc = jax.lax.stop_gradient(critic_params["params"]["q_0"]["encoder"])
        return {"params": {**actor_params["params"], "encoder": enc}}

    def preact(self, actor_params: PyTree, critic_params: PyTree, obs: PyTree) -> jax.Array:
        """The actor's outputs before the tanh. ``obs (B, ...) -> (B, A)``."""
        return self.actor.apply(self.actor_full_params(actor_params, critic_params), obs)

    def policy(self, actor_params: PyTree, critic_params: PyTree, obs: PyTree) -> jax.Array:
        """Deterministic actions ``tanh(actor(obs))``. ``obs (B, ...) -> (B, A)``."""
        return deterministic_action(self.preact(actor_params, critic_params, obs), self.action_size)

    def q(self, critic_params: PyTree, obs: PyTree, action: jax.Array) -> jax.Array:
        """Q values of every critic. ``obs (B, ...), action (B, A) -> (B, num_critics)``."""
        return self.critic.apply(critic_params, obs, action)


def make_networks(config: DDPGConfig, action_size: int) -> Networks:
    """Actor and critic modules for ``config``."""
    actor_cfg = config.actor_network
    if config.shared_encoder:
        c = config.critic_network
        actor_cfg = dataclasses.replace(
            actor_cfg,
            cnn_channels=c.cnn_channels,
            cnn_kernels=c.cnn_kernels,
            cnn_strides=c.cnn_strides,
            cnn_dense=c.cnn_dense,
            state_hidden=c.state_hidden,
            obs_keys=c.obs_keys,
        )
    return Networks(
        PolicyNetwork(actor_cfg, action_size),
        CriticEnsemble(config.critic_network, config.num_critics),
        action_size,
        config.shared_encoder,
    )
