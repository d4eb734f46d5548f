"""PPO's training iteration and its entry points ``train`` / ``restore_policy`` (the host loop:
``mjxcath.algos.loop``).

Brax's PPO building blocks (``NormalTanhDistribution``, ``running_statistics``, ``PPONetworks``) run inside our
own jitted iteration; brax's ``ppo.train`` is not used (brax 0.14.2 calls ``jax.device_put_replicated``, which
jax >= 0.10 removed). One training iteration (``Learner.train_iteration``) does, for ``num_envs`` envs:

1. unroll ``unroll_length`` steps with the stochastic policy (``Learner.rollout``), recording ``V(obs_t)`` and
   the value of the true next observation (``info["final_obs"]`` after a done step: the env auto-resets), and
   the reward, optionally divided by the running std of the discounted return (``reward_normalization``);
2. computes GAE (``compute_gae``), bootstrapping on time-out (truncation) but not on termination;
3. updates the running observation statistics (float leaves only; images are scaled by the encoder);
4. runs ``num_epochs`` passes of ``num_minibatches`` clipped-surrogate updates (``compute_loss``), on
   random-shifted images with ``augment_shift``, at a constant or linearly decaying learning rate; during the
   first ``value_warmup_steps`` env steps the value alone learns.
The whole training state is one pytree (``TrainState``), so a checkpointed run resumes exactly.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as brax_ppo_networks
from flax import struct

from mjxcath.algos import acting, augment, checkpoint, loop
from mjxcath.algos.bc import load_actor_params
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.logging import ProgressFn
from mjxcath.algos.networks import NetworkConfig
from mjxcath.algos.optim import make_optimizer
from mjxcath.algos.ppo.config import PPOConfig
from mjxcath.algos.ppo.losses import Batch, compute_gae, compute_loss, termination_of
from mjxcath.algos.ppo.networks import (
    PPOParams,
    PPOPolicyParams,
    deterministic_policy_params,
    float_part,
    init_normalizer,
    make_networks,
)
from mjxcath.algos.ppo.rewards import RewardNormState, init_reward_norm, reward_std, update_reward_norm
from mjxcath.envs.base import Env, Observation, State

ALGO = "ppo"
Params = Any
Metrics = dict[str, jax.Array]

#: TrainState fields holding per-env data -> their env axis (split across devices when num_devices > 1).
DATA_PARALLEL_AXES: dict[str, int] = {"env_state": 0, "stats": 0, "reward_norm": 0}


@struct.dataclass
class TrainState:
    """Everything a run needs to continue exactly: learner, env batch, episode statistics, counters, rng."""

    params: PPOParams
    opt_state: optax.OptState
    normalizer: running_statistics.RunningStatisticsState
    env_state: State
    stats: acting.EpisodeStats
    rng: jax.Array
    env_steps: jax.Array  # int32 scalar, transitions collected so far
    iteration: jax.Array  # int32 scalar
    # with config.reward_normalization, else None (the last field: checkpoints written before it still fit)
    reward_norm: RewardNormState | None = None


@struct.dataclass
class Rollout:
    """One unroll, every leaf ``[T, B, ...]``: what the update and GAE need (no next observations)."""

    obs: Observation
    raw_action: jax.Array  # pre-tanh sample
    log_prob: jax.Array  # behaviour log-prob of raw_action
    reward: jax.Array  # the training reward: normalised (reward_normalization), times config.reward_scaling
    value: jax.Array  # V(obs_t)
    next_value: jax.Array  # V(true next obs): V(final_obs) where done
    termination: jax.Array
    done: jax.Array


def policy_params_of(ts: TrainState) -> PPOPolicyParams:
    """The trained parameters of a training state, in brax's order."""
    return PPOPolicyParams(ts.normalizer, ts.params.policy, ts.params.value)


def make_lr_schedule(config: PPOConfig, num_iterations: int | None) -> optax.Schedule:
    """The learning rate as a function of the gradient-step count (the optimiser's ``count``): constant, or
    ``learning_rate * (1 - i / num_iterations)`` in iteration ``i = count // updates_per_iteration`` (cleanrl's
    linear annealing; never below 0)."""
    lr = config.learning_rate
    if config.lr_schedule == "constant":
        return lambda count: jnp.full((), lr, jnp.float32)
    if num_iterations is None:
        raise ValueError(
            "PPOConfig.lr_schedule='linear' needs the run's length: Learner.create(..., total_steps=)"
        )
    per_iteration = config.updates_per_iteration

    def schedule(count: jax.Array) -> jax.Array:
        frac = 1.0 - (count // per_iteration).astype(jnp.float32) / num_iterations
        return lr * jnp.maximum(frac, 0.0)

    return schedule


def explained_variance(values: jax.Array, returns: jax.Array) -> jax.Array:
    """``1 - Var(returns - values) / Var(returns)`` over all elements (1: perfect, 0: no better than the mean;
    0 where the returns do not vary)."""
    var_y = jnp.var(returns)
    return jnp.where(var_y > 0, 1.0 - jnp.var(returns - values) / jnp.where(var_y > 0, var_y, 1.0), 0.0)


@dataclasses.dataclass(frozen=True, eq=False)
class Learner:
    """The static parts for one (env, config, num_envs): networks, optimiser; pure training functions
    (``mjxcath.algos.loop.Learner``)."""

    env: Env
    config: PPOConfig
    num_envs: int
    nets: brax_ppo_networks.PPONetworks
    optimizer: optax.GradientTransformation
    lr_schedule: optax.Schedule
    example_obs: Any
    name: str = ALGO

    @staticmethod
    def create(env: Env, config: PPOConfig, num_envs: int, total_steps: int | None = None) -> Learner:
        """Build the learner for ``env``, ``config`` and ``num_envs`` parallel envs; ``total_steps``
        (``LoopConfig.total_steps``) sets the length of a ``linear`` learning-rate schedule."""
        config.check_loop(LoopConfig(num_envs=num_envs))
        example = acting.example_obs(env)
        iterations = None
        if total_steps is not None:
            iterations = loop.num_iterations(total_steps, config.batch_size(num_envs))
        schedule = make_lr_schedule(config, iterations)
        lr: float | optax.Schedule = config.learning_rate if config.lr_schedule == "constant" else schedule
        return Learner(
            env=env,
            config=config,
            num_envs=num_envs,
            nets=make_networks(env.observation_shape, env.action_size, config, example),
            optimizer=make_optimizer(lr, config.max_grad_norm),
            lr_schedule=schedule,
            example_obs=example,
        )

    # the loop's contract
    @property
    def steps_per_iteration(self) -> int:
        """Transitions collected per iteration (num_envs * unroll_length)."""
        return self.config.batch_size(self.num_envs)

    @property
    def data_parallel_axes(self) -> dict[str, int]:
        """``DATA_PARALLEL_AXES``."""
        return DATA_PARALLEL_AXES

    @property
    def policy_network(self) -> NetworkConfig:
        """The policy's architecture."""
        return self.config.policy_network

    @property
    def policy_output_size(self) -> int:
        """``[loc, std_raw]``: two outputs per action."""
        return 2 * self.env.action_size

    def policy_params(self, ts: TrainState) -> Params:
        """``deterministic_policy_params``: the policy with the observation normaliser folded in."""
        return deterministic_policy_params(self.config, policy_params_of(ts), self.example_obs)

    def reward_unit(self, ts: TrainState) -> jax.Array:
        """Env reward per training reward: ``sqrt(var + eps) / reward_scaling`` with reward normalisation,
        else ``1 / reward_scaling``."""
        unit = jnp.full((), 1.0 / self.config.reward_scaling, jnp.float32)
        return unit if ts.reward_norm is None else unit * reward_std(ts.reward_norm)

    def value(self, ts: TrainState, obs: Observation) -> jax.Array:
        """The value network at ``obs (B, ...)`` in env-reward units (reward scaling and normalisation
        undone): ``(B,)``, the stochastic policy's discounted return as the critic estimates it (the loop's
        critic-calibration check compares it with evaluation returns)."""
        return self.nets.value_network.apply(ts.normalizer, ts.params.value, obs) * self.reward_unit(ts)

    @property
    def discount(self) -> float:
        """The discount ``value`` estimates returns with."""
        return self.config.discounting

    # init
    def init(self, rng: jax.Array) -> TrainState:
        """Fresh training state: initialised networks and ``num_envs`` reset envs."""
        rng, k_pol, k_val, k_env = jax.random.split(rng, 4)
        params = PPOParams(
            policy=self.nets.policy_network.init(k_pol), value=self.nets.value_network.init(k_val)
        )
        env_state = acting.batched_reset(self.env, k_env, self.num_envs)
        return TrainState(
            params=params,
            opt_state=self.optimizer.init(params),
            normalizer=init_normalizer(self.example_obs),
            env_state=env_state,
            stats=acting.init_episode_stats(env_state),
            rng=rng,
            env_steps=jnp.zeros((), jnp.int32),
            iteration=jnp.zeros((), jnp.int32),
            reward_norm=init_reward_norm(self.num_envs) if self.config.reward_normalization else None,
        )

    def fresh_start(self, ts: TrainState) -> TrainState:
        """A new run's state after ``init``: the policy from ``config.init_actor`` when given (the loop calls this
        once, outside jit; a resumed run has its checkpoint instead)."""
        if not self.config.init_actor:
            return ts
        try:
            policy = load_actor_params(
                self.config.init_actor, self.policy_network, self.policy_output_size, ts.params.policy
            )
        except (OSError, ValueError) as exc:
            raise loop.StartError(f"cannot start the policy from {self.config.init_actor}: {exc}") from None
        params = ts.params.replace(policy=policy)
        return ts.replace(params=params, opt_state=self.optimizer.init(params))

    # acting
    def rollout(self, ts: TrainState, key: jax.Array) -> tuple[TrainState, Rollout]:
        """Unroll ``unroll_length`` steps of all envs with the stochastic policy (parameters unchanged).

        Values of the true next observations are computed on the fly, so next observations (images) are never
        stored. Updates ``ts.env_state``, the episode statistics ``ts.stats`` and the reward normaliser
        ``ts.reward_norm``.
        """
        nets, cfg = self.nets, self.config
        dist = nets.parametric_action_distribution
        value_fn = functools.partial(nets.value_network.apply, ts.normalizer, ts.params.value)
        Carry = tuple[State, acting.EpisodeStats, RewardNormState | None]

        def one_step(carry: Carry, k: jax.Array) -> tuple[Carry, Rollout]:
            state, stats, reward_norm = carry
            logits = nets.policy_network.apply(ts.normalizer, ts.params.policy, state.obs)
            raw = dist.sample_no_postprocessing(logits, k)
            nstate = acting.batched_step(self.env, state, dist.postprocess(raw))
            reward = nstate.reward
            if reward_norm is not None:
                reward_norm, reward = update_reward_norm(reward_norm, reward, nstate.done, cfg.discounting)
            out = Rollout(
                obs=state.obs,
                raw_action=raw,
                log_prob=dist.log_prob(logits, raw),
                reward=reward * cfg.reward_scaling,
                value=value_fn(state.obs),
                next_value=value_fn(acting.true_next_obs(nstate)),
                termination=termination_of(nstate),
                done=nstate.done.astype(jnp.float32),
            )
            return (nstate, acting.update_episode_stats(stats, nstate), reward_norm), out

        keys = jax.random.split(key, cfg.unroll_length)
        carry = (ts.env_state, ts.stats, ts.reward_norm)
        (env_state, stats, reward_norm), data = jax.lax.scan(one_step, carry, keys)
        return ts.replace(env_state=env_state, stats=stats, reward_norm=reward_norm), data

    # learning
    def train_iteration(self, ts: TrainState) -> tuple[TrainState, Metrics, jax.Array]:
        """Collect one unroll and run the PPO epochs on it. Returns the state, the iteration's metrics (loss
        means and diagnostics) and a weight of 1 (every iteration updates)."""
        cfg, nets = self.config, self.nets
        batch_size = self.steps_per_iteration
        minibatch_size = batch_size // cfg.num_minibatches
        key, k_roll, k_upd = jax.random.split(ts.rng, 3)
        ts, data = self.rollout(ts, k_roll)
        advantages, returns = compute_gae(
            data.reward,
            data.value,
            data.next_value,
            data.termination,
            data.done,
            cfg.discounting,
            cfg.gae_lambda,
        )
        normalizer = ts.normalizer
        if cfg.normalize_observations:
            part = float_part(data.obs)
            if part is not None:
                normalizer = running_statistics.update(normalizer, part)
        flat = jax.tree.map(
            lambda x: x.reshape((batch_size, *x.shape[2:])),
            Batch(data.obs, data.raw_action, data.log_prob, advantages, returns),
        )
        grad_fn = jax.value_and_grad(compute_loss, has_aux=True)
        # 0 while only the value learns (value_warmup_steps), then 1: the policy's updates are dropped, not its
        # gradients, so Adam's moments follow the surrogate's and its first real steps have their usual size
        policy_weight = (ts.env_steps >= cfg.value_warmup_steps).astype(jnp.float32)

        def minibatch_step(
            carry: tuple[PPOParams, optax.OptState], x: tuple[Batch, jax.Array]
        ) -> tuple[tuple[PPOParams, optax.OptState], Metrics]:
            params, opt_state = carry
            mb, k = x
            if cfg.augment_shift > 0:
                k, k_aug = jax.random.split(k)
                mb = mb.replace(obs=augment.shift_observations(mb.obs, k_aug, cfg.augment_shift))
            (_, metrics), grads = grad_fn(params, normalizer, mb, k, nets, cfg)
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            if cfg.value_warmup_steps > 0:  # off by default: no extra work on the update path
                updates = updates.replace(policy=jax.tree.map(lambda u: u * policy_weight, updates.policy))
            grad_norm = optax.tree.norm(grads)
            metrics["grad_norm"] = grad_norm
            clipped = grad_norm > cfg.max_grad_norm if cfg.max_grad_norm > 0 else jnp.zeros((), bool)
            metrics["grad_clipped"] = clipped.astype(jnp.float32)
            return (optax.apply_updates(params, updates), opt_state), metrics

        def epoch(
            carry: tuple[PPOParams, optax.OptState], k: jax.Array
        ) -> tuple[tuple[PPOParams, optax.OptState], Metrics]:
            k_perm, k_mb = jax.random.split(k)
            perm = jax.random.permutation(k_perm, batch_size)
            mbs = jax.tree.map(
                lambda x: x[perm].reshape((cfg.num_minibatches, minibatch_size, *x.shape[1:])), flat
            )
            return jax.lax.scan(minibatch_step, carry, (mbs, jax.random.split(k_mb, cfg.num_minibatches)))

        (params, opt_state), losses = jax.lax.scan(
            epoch, (ts.params, ts.opt_state), jax.random.split(k_upd, cfg.num_epochs)
        )
        metrics = {k: jnp.mean(v) for k, v in losses.items()}
        metrics["value_mean"] = jnp.mean(data.value)
        metrics["reward_per_step"] = jnp.mean(data.reward)
        metrics["explained_variance"] = explained_variance(data.value, returns)
        metrics["policy_weight"] = policy_weight
        metrics["learning_rate"] = self.lr_schedule(ts.iteration * cfg.updates_per_iteration)
        if ts.reward_norm is not None:
            metrics["reward_norm_std"] = reward_std(ts.reward_norm)
        ts = ts.replace(
            params=params,
            opt_state=opt_state,
            normalizer=normalizer,
            rng=key,
            env_steps=ts.env_steps + batch_size,
            iteration=ts.iteration + 1,
        )
        return ts, metrics, jnp.ones((), jnp.float32)

    def train_chunk(self, ts: TrainState, num_iterations: jax.Array) -> tuple[TrainState, Metrics]:
        """``num_iterations`` iterations (``loop.scan_chunk``): loss means, episode statistics since the
        previous chunk."""
        return loop.scan_chunk(self.train_iteration, ts, num_iterations)


def train(
    env: Env,
    config: PPOConfig,
    loop_config: LoopConfig,
    *,
    run_dir: str | None = None,
    progress_fn: ProgressFn | None = None,
    eval_env: Env | None = None,
    resume: bool = False,
) -> tuple[Params, dict[str, float]]:
    """Train PPO on ``env`` (unbatched; vmapped over ``loop_config.num_envs``) with ``mjxcath.algos.loop.train``.

    Returns:
      ``(policy_params, metrics)``: params of ``networks.PolicyNetwork(config.policy_network, 2 * A)`` with the
      observation normaliser folded in (``deterministic_policy_params``), so ``tanh(out[..., :A])`` on raw
      observations is the deterministic action; and the last reported metrics.
    """
    learner = Learner.create(env, config, loop_config.num_envs, loop_config.total_steps)
    return loop.train(
        learner, loop_config, run_dir=run_dir, progress_fn=progress_fn, eval_env=eval_env, resume=resume
    )


def restore_train_state(run_dir: str, target: TrainState, step: int | None = None) -> TrainState:
    """The training state checkpointed at ``step`` (default newest) in ``run_dir``, shaped like ``target``."""
    return checkpoint.restore_checkpoint(run_dir, target, step)


def restore_policy(run_dir: str, env: Env, step: int | None = None) -> tuple[NetworkConfig, Params, int]:
    """``(network_config, policy_params, output_size)`` of checkpoint ``step`` (default newest).

    ``policy_params`` are ``deterministic_policy_params`` (normaliser folded in) of a
    ``networks.PolicyNetwork(network_config, output_size)``; ``output_size = 2 * env.action_size``.
    """
    return loop.restore_policy(run_learner(run_dir, env), run_dir, step)


def run_learner(run_dir: str, env: Env) -> Learner:
    """The learner of the run in ``run_dir`` (its saved config) on ``env``."""
    _, config = checkpoint.load_config(run_dir, PPOConfig)
    assert isinstance(config, PPOConfig)
    run = checkpoint.load_loop_config(run_dir)
    return Learner.create(env, config, run.num_envs, run.total_steps)


def restore_learner(run_dir: str, env: Env, step: int | None = None) -> tuple[Learner, TrainState]:
    """``(learner, train_state)`` of checkpoint ``step`` (default newest) of ``run_dir``."""
    learner = run_learner(run_dir, env)
    return learner, loop.restore_state(learner, run_dir, step)
