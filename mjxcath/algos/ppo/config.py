"""``PPOConfig``: PPO's hyper-parameters (run settings such as the seed, budget and env batch: ``LoopConfig``)."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal

import tyro

from mjxcath.algos.config import LoopConfig, check_at_least
from mjxcath.algos.networks import NetworkConfig


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (defaults follow the paper: lr 3e-4, 600k steps, NatureCNN from images)."""

    unroll_length: int = 32
    """Steps per env per iteration; an iteration collects ``num_envs * unroll_length`` transitions."""
    num_minibatches: int = 8
    """Minibatches per epoch; must divide ``num_envs * unroll_length``."""
    num_epochs: int = 4
    """Passes over the collected batch per iteration."""
    learning_rate: float = 3e-4
    """Adam learning rate (paper: 3e-4); the initial one under a schedule."""
    lr_schedule: Literal["constant", "linear"] = "constant"
    """``constant`` (paper), or ``linear``: decayed to 0 over the run's iterations as cleanrl does,
    ``learning_rate * (1 - i / N)`` in iteration ``i`` of ``N`` (constant within an iteration's epochs); ``N``
    comes from ``LoopConfig.total_steps``, so extending a finished run stretches the decay."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip; <= 0 disables it (``train/grad_clipped``: the fraction of updates it clipped)."""
    discounting: float = 0.99
    """Discount factor gamma."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clipping_epsilon: Annotated[float, tyro.conf.arg(aliases=("--clip-eps",))] = 0.2
    """PPO ratio clip."""
    entropy_cost: float = 1e-3
    """Weight of the entropy bonus."""
    vf_coefficient: float = 0.5
    """Weight of the value loss (loss = 0.5 * vf_coefficient * (V - return)^2)."""
    reward_scaling: float = 1.0
    """Rewards are multiplied by this before GAE (after ``reward_normalization``)."""
    reward_normalization: bool = False
    """Divide rewards by a running estimate of the std of the discounted return (``gamma = discounting``):
    cleanrl's ``gym.wrappers.NormalizeReward``, see ``mjxcath.algos.ppo.rewards``; its state is part of the
    training state. Off by default (the paper's runs used raw rewards); the navigation reward (minus the
    distance to the target in metres per step, +10 on success) is small per step, which this corrects."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch."""
    normalize_observations: bool = True
    """Running mean/std normalisation of the float (vector) observation leaves (a state observation; ``state``
    and ``proprio`` of a dict one), each network normalising the keys it reads; images are never normalised."""
    augment_shift: int = 0
    """Random-shift augmentation of image observations in every minibatch (``augment.random_shift``: pad by
    this many pixels, crop back at a random offset; RAD / DrQ); 0 = off. The rollout itself acts on raw images."""
    policy_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Policy architecture (NatureCNN for images, as DDPG's actor); outputs ``2 * action_size`` logits.
    ``init="orthogonal"`` gives cleanrl's initialisation (head gain ``head_init_scale``, 0.01 by default);
    ``obs_keys`` restricts it to some keys of a dict observation (e.g. ``("pixels", "proprio")``)."""
    value_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Value architecture (its own encoder). cleanrl's orthogonal initialisation has a value head of gain 1:
    ``init="orthogonal", head_init_scale=1.0``. ``obs_keys=("state",)`` gives a critic on the privileged state
    (asymmetric actor-critic, with the env's ``obs_type="both"``) beside a policy on ``("pixels", "proprio")``."""
    value_warmup_steps: int = 0
    """Env steps at the start of a run in which only the value network learns: the policy's parameter updates
    are dropped until ``env_steps >= value_warmup_steps`` (its gradients still feed Adam's moments, so its first
    steps after are of the usual size). A policy started from ``init_actor`` is otherwise moved by the
    advantages of an untrained value, which are noise, and loses what it was cloned from. 0 = off."""
    init_noise_std: float = 1.0
    """Initial std of the pre-tanh Gaussian (softplus offset of the std logits at init)."""
    init_actor: str | None = None
    """A policy file (``policy.npz``, e.g. behaviour cloning's, ``scripts/train_bc.py``) the policy starts from:
    its outputs give the Gaussian's mean, the std starts at ``init_noise_std``; its network must be
    ``policy_network``. The file acts on raw observations, so this needs ``normalize_observations`` off."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("unroll_length", "num_minibatches", "num_epochs"):
            check_at_least(owner, name, getattr(self, name), 1)
        for name in ("learning_rate", "clipping_epsilon", "entropy_cost", "vf_coefficient"):
            check_at_least(owner, name, getattr(self, name), 0.0)
        check_at_least(owner, "init_noise_std", self.init_noise_std, 2e-3)
        check_at_least(owner, "augment_shift", self.augment_shift, 0, "0 = no augmentation")
        check_at_least(owner, "value_warmup_steps", self.value_warmup_steps, 0, "0 = off")
        if not self.reward_scaling > 0:
            raise ValueError(f"{owner}.reward_scaling must be > 0, got {self.reward_scaling}")
        if self.init_actor and self.normalize_observations:
            raise ValueError(
                f"{owner}.init_actor: the policy file acts on raw observations and normalize_observations would "
                "feed it normalised ones: pass --no-normalize-observations with --init-actor"
            )
        if self.lr_schedule not in ("constant", "linear"):
            raise ValueError(f"{owner}.lr_schedule must be 'constant' or 'linear', got {self.lr_schedule!r}")
        for name in ("discounting", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{owner}.{name} must be in [0, 1], got {getattr(self, name)}")

    def batch_size(self, num_envs: int) -> int:
        """Transitions collected per iteration."""
        return num_envs * self.unroll_length

    @property
    def updates_per_iteration(self) -> int:
        """Gradient steps per iteration (``num_epochs * num_minibatches``)."""
        return self.num_epochs * self.num_minibatches

    def check_loop(self, loop: LoopConfig) -> None:
        """The minibatches must split an iteration's ``num_envs * unroll_length`` transitions evenly."""
        if self.batch_size(loop.num_envs) % self.num_minibatches:
            raise ValueError(
                f"num_envs * unroll_length = {loop.num_envs} * {self.unroll_length} is not divisible by "
                f"num_minibatches = {self.num_minibatches}: choose num_minibatches dividing "
                f"{self.batch_size(loop.num_envs)}"
            )
