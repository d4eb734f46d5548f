"""DDPG (deterministic tanh actor, Q critic, Polyak target networks) for thousands of parallel envs.

* ``config``: ``DDPGConfig``, the hyper-parameters;
* ``networks``: ``Networks`` (actor, critic, shared encoder), ``make_networks``;
* ``losses``: ``compute_critic_loss``, ``compute_actor_loss``, ``polyak``;
* ``train``: ``TrainState``, ``Learner`` (one jitted iteration: collect, replay, updates), ``train`` and
  ``restore_learner``, ``restore_policy`` (the host loop is ``mjxcath.algos.loop``).
"""

from mjxcath.algos.ddpg.config import DDPGConfig
from mjxcath.algos.ddpg.losses import SATURATED_PREACT, compute_actor_loss, compute_critic_loss, polyak
from mjxcath.algos.ddpg.networks import Networks, make_networks
from mjxcath.algos.ddpg.train import (
    ALGO,
    DATA_PARALLEL_AXES,
    Learner,
    TrainState,
    restore_learner,
    restore_policy,
    train,
)

CONFIG_CLASS = DDPGConfig

__all__ = [
    "ALGO",
    "CONFIG_CLASS",
    "DATA_PARALLEL_AXES",
    "DDPGConfig",
    "Learner",
    "Networks",
    "SATURATED_PREACT",
    "TrainState",
    "compute_actor_loss",
    "compute_critic_loss",
    "make_networks",
    "polyak",
    "restore_learner",
    "restore_policy",
    "train",
]
