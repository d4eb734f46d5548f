"""Proximal Policy Optimisation (PPO) on mjxcath envs, fully on device.

* ``config``: ``PPOConfig``, the hyper-parameters;
* ``networks``: brax-compatible ``make_networks``, observation normalisation, ``fold_normalizer``;
* ``losses``: ``compute_gae`` (truncation bootstrapping), ``compute_loss`` (clipped surrogate);
* ``rewards``: reward normalisation by the running std of the discounted return;
* ``train``: ``TrainState``, ``Learner`` (one jitted iteration: rollout, GAE, epochs), ``train`` and
  ``restore_learner``, ``restore_policy`` (the host loop is ``mjxcath.algos.loop``).
"""

from mjxcath.algos.ppo.config import PPOConfig
from mjxcath.algos.ppo.losses import Batch, compute_gae, compute_loss, termination_of
from mjxcath.algos.ppo.networks import (
    PPOParams,
    PPOPolicyParams,
    deterministic_action,
    deterministic_policy_params,
    float_part,
    fold_normalizer,
    init_normalizer,
    make_networks,
    normalize_obs,
    select_keys,
)
from mjxcath.algos.ppo.rewards import RewardNormState, init_reward_norm, reward_std, update_reward_norm
from mjxcath.algos.ppo.train import (
    ALGO,
    DATA_PARALLEL_AXES,
    Learner,
    Rollout,
    TrainState,
    explained_variance,
    make_lr_schedule,
    policy_params_of,
    restore_learner,
    restore_policy,
    restore_train_state,
    train,
)

CONFIG_CLASS = PPOConfig

__all__ = [
    "ALGO",
    "Batch",
    "CONFIG_CLASS",
    "DATA_PARALLEL_AXES",
    "Learner",
    "PPOConfig",
    "PPOParams",
    "PPOPolicyParams",
    "RewardNormState",
    "Rollout",
    "TrainState",
    "compute_gae",
    "compute_loss",
    "deterministic_action",
    "deterministic_policy_params",
    "explained_variance",
    "float_part",
    "fold_normalizer",
    "init_normalizer",
    "init_reward_norm",
    "make_lr_schedule",
    "make_networks",
    "normalize_obs",
    "policy_params_of",
    "restore_learner",
    "restore_policy",
    "restore_train_state",
    "reward_std",
    "select_keys",
    "termination_of",
    "train",
    "update_reward_norm",
]
