"""``DDPGConfig``: DDPG's hyper-parameters (run settings such as the seed, budget and env batch: ``LoopConfig``)."""

from __future__ import annotations

import dataclasses

from mjxcath.algos.config import LoopConfig, check_at_least
from mjxcath.algos.networks import NetworkConfig

NOISE_TYPES = ("gaussian", "ou")


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyper-parameters. Step counts are env steps summed over all parallel envs."""

    unroll_length: int = 1
    """Env steps per env per training iteration."""
    replay_ratio: float = 0.125
    """Gradient steps per env step: each iteration makes ``round(replay_ratio * num_envs * unroll_length)``
    updates (docs/ALGORITHMS.md: 8 updates per 1024 env steps left the critic starved)."""
    updates_per_iteration: int | None = None
    """Gradient steps per training iteration, overriding ``replay_ratio`` when set."""
    batch_size: int = 256
    """Transitions per gradient step."""
    replay_size: int = 300_000
    """Replay capacity in transitions (rounded down to a multiple of num_envs)."""
    replay_compact_pixels: bool = True
    """For pixel envs with ``render_from_state``: store render states, re-render sampled batches."""
    warmup_steps: int = 5_000
    """Env steps with uniform random actions at the start."""
    learning_starts: int = 5_000
    """Env steps before the first gradient step."""
    gamma: float = 0.99
    """Discount."""
    n_step: int = 3
    """n of n-step returns (1 = one-step TD)."""
    tau: float = 0.02
    """Polyak factor: target <- (1 - tau) target + tau online."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip (0 = off)."""
    actor_preact_penalty: float = 1e-3
    """Coefficient c of ``c * mean(sum(u^2))`` over the actor's pre-tanh outputs u, added to its loss (0 = off):
    keeps the actor inside tanh's range where the critic's gradient still reaches it (docs/RESULTS.md: a
    saturated actor at |u| ~ 43 never recovered)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this in the critic target."""
    noise_type: str = "gaussian"
    """Exploration noise: gaussian | ou (Ornstein-Uhlenbeck, reset at episode ends)."""
    noise_std: float = 0.3
    """Noise scale (Gaussian std, or OU sigma) of env 0."""
    noise_std_max: float = 0.0
    """If > noise_std: per-env noise scales spread linearly from noise_std (env 0) to this (last env)."""
    ou_theta: float = 0.15
    """OU mean-reversion rate."""
    ou_dt: float = 0.01
    """OU time step."""
    noise_std_final: float | None = 0.05
    """Noise scale at the end of the linear noise schedule (None: constant ``noise_std``)."""
    noise_decay_steps: int = 60_000
    """Env steps over which the noise scale goes linearly from ``noise_std`` to ``noise_std_final``."""
    twin_critics: bool = True
    """TD3's clipped double Q: two critics, the target is the smaller of their target values."""
    target_noise: float = 0.2
    """TD3's target policy smoothing: std of the Gaussian noise added to the target action (0 = off)."""
    target_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise."""
    actor_delay: int = 2
    """Critic updates per actor (and target) update (TD3: 2)."""
    augment_shift: int = 4
    """Random-shift augmentation of image observations in sampled batches (DrQ): pad by this many pixels
    (edge replicate) and crop back at a random offset, per sample (0 = off)."""
    shared_encoder: bool = False
    """Actor uses the critic's encoder (no actor gradient into it); otherwise separate encoders."""
    actor_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Actor architecture (its encoder fields are replaced by the critic's when shared_encoder)."""
    critic_network: NetworkConfig = dataclasses.field(default_factory=lambda: NetworkConfig(layer_norm=True))
    """Critic architecture."""
    init_actor: str | None = None
    """A policy file (``policy.npz``, e.g. behaviour cloning's, ``scripts/train_bc.py``) the actor and its target
    start from; its network must be ``actor_network``."""
    demos: tuple[str, ...] = ()
    """Demonstration files or folders (``mjxcath.algos.demos``: ``scripts/record_demos.py``, ``scripts/teleop.py
    --record``) written into the replay buffer before the first env step (recorded on the same env: same
    observations and rewards)."""
    pretrain_updates: int = 0
    """Gradient steps (critic, and the actor every ``actor_delay``-th) on the replay buffer holding ``demos``
    before the first env step: DDPGfD's pre-training, so the critic knows the demonstrations' returns before the
    actor follows it (0 = off)."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if self.noise_type not in NOISE_TYPES:
            raise ValueError(f"{owner}.noise_type must be one of {NOISE_TYPES}, got {self.noise_type!r}")
        for name in ("unroll_length", "n_step", "batch_size", "replay_size", "actor_delay"):
            check_at_least(owner, name, getattr(self, name), 1)
        if self.updates_per_iteration is not None:
            check_at_least(owner, "updates_per_iteration", self.updates_per_iteration, 0)
        check_at_least(owner, "replay_ratio", self.replay_ratio, 0.0)
        for name in (
            "warmup_steps",
            "learning_starts",
            "noise_std",
            "noise_std_max",
            "noise_decay_steps",
            "target_noise",
            "target_noise_clip",
            "augment_shift",
        ):
            check_at_least(owner, name, getattr(self, name), 0)
        check_at_least(owner, "actor_preact_penalty", self.actor_preact_penalty, 0.0, "0 = off")
        if self.noise_std_final is not None:
            check_at_least(owner, "noise_std_final", self.noise_std_final, 0.0)
        check_at_least(owner, "actor_lr", self.actor_lr, 0.0)
        check_at_least(owner, "critic_lr", self.critic_lr, 0.0)
        check_at_least(owner, "ou_dt", self.ou_dt, 1e-12)
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"{owner}.gamma must be in [0, 1], got {self.gamma}")
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"{owner}.tau must be in [0, 1], got {self.tau}")
        check_at_least(owner, "pretrain_updates", self.pretrain_updates, 0)
        if self.pretrain_updates and not self.demos:
            raise ValueError(f"{owner}.pretrain_updates trains on the demonstrations: pass demos too")
        if self.init_actor and self.shared_encoder:
            raise ValueError(
                f"{owner}.init_actor starts the actor's own encoder; with shared_encoder the actor uses the "
                "critic's: pass one of them"
            )

    def updates(self, num_envs: int) -> int:
        """Gradient steps per training iteration of ``num_envs`` envs."""
        if self.updates_per_iteration is not None:
            return self.updates_per_iteration
        return (
            max(1, round(self.replay_ratio * num_envs * self.unroll_length)) if self.replay_ratio > 0 else 0
        )

    @property
    def num_critics(self) -> int:
        """Critic heads: 2 with ``twin_critics``."""
        return 2 if self.twin_critics else 1

    def check_loop(self, loop: LoopConfig) -> None:
        """Checks that need the run's settings too (none for DDPG)."""

    def replay_rows(self, num_envs: int) -> int:
        """Rows T of the time-major replay buffer (T * num_envs transitions)."""
        return max(self.replay_size // num_envs, self.unroll_length, self.n_step + 1)
