"""``PPOConfig``: PPO's hyper-parameters (run settings such as the seed, budget and env batch: ``LoopConfig``)."""

from __future__ import annotations

import dataclasses
from typing import Annotated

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
    """Adam learning rate (paper: 3e-4)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip; <= 0 disables it."""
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
    """Rewards are multiplied by this before GAE."""
    normalize_advantage: bool = True
    """Standardise advantages per minibatch."""
    normalize_observations: bool = True
    """Running mean/std normalisation of the float (vector) observation leaves (a state observation; ``state``
    and ``proprio`` of a dict one), each network normalising the keys it reads; images are never normalised."""
    policy_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Policy architecture (NatureCNN for images, as DDPG's actor); outputs ``2 * action_size`` logits."""
    value_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Value architecture (its own encoder). ``obs_keys=("state",)`` gives a critic on the privileged state
    (asymmetric actor-critic, with the env's ``obs_type="both"``) beside a policy on ``("pixels", "proprio")``."""
    init_noise_std: float = 1.0
    """Initial std of the pre-tanh Gaussian (softplus offset of the std logits at init)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for name in ("unroll_length", "num_minibatches", "num_epochs"):
            check_at_least(owner, name, getattr(self, name), 1)
        for name in ("learning_rate", "clipping_epsilon", "entropy_cost", "vf_coefficient"):
            check_at_least(owner, name, getattr(self, name), 0.0)
        check_at_least(owner, "init_noise_std", self.init_noise_std, 2e-3)
        for name in ("discounting", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{owner}.{name} must be in [0, 1], got {getattr(self, name)}")

    def batch_size(self, num_envs: int) -> int:
        """Transitions collected per iteration."""
        return num_envs * self.unroll_length

    def check_loop(self, loop: LoopConfig) -> None:
        """The minibatches must split an iteration's ``num_envs * unroll_length`` transitions evenly."""
        if self.batch_size(loop.num_envs) % self.num_minibatches:
            raise ValueError(
                f"num_envs * unroll_length = {loop.num_envs} * {self.unroll_length} is not divisible by "
                f"num_minibatches = {self.num_minibatches}: choose num_minibatches dividing "
                f"{self.batch_size(loop.num_envs)}"
            )
