"""DDPG's training iteration and its entry points ``train`` / ``restore_policy`` (the host loop:
``mjxcath.algos.loop``).

One training iteration (``Learner.train_iteration``) is a pure function of the ``TrainState`` pytree:
  1. every env takes ``unroll_length`` steps with the actor + exploration noise (Gaussian or
     Ornstein-Uhlenbeck, independent per env; uniform random actions for the first ``warmup_steps`` steps);
  2. the transitions are written to a device ring buffer (``replay``), as render states when
     ``replay_compact_pixels`` and the env has ``render_from_state``;
  3. ``config.updates(num_envs)`` gradient steps (the replay ratio times the env steps of the iteration) on sampled (optionally n-step, optionally random-shifted)
     batches: the critics (TD3's clipped double Q and target smoothing when configured), then every
     ``actor_delay``-th step the actor and the Polyak averaging of both targets.
Bootstrapping: truncated episodes bootstrap from ``info["final_obs"]``; terminated ones do not.
The full state (params, targets, optimiser states, replay, env states, noise, rngs, counters) is
checkpointed, so a killed run resumes to the same final parameters as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mjxcath.algos import acting, augment, demos, loop, replay
from mjxcath.algos.bc import load_actor_params
from mjxcath.algos.checkpoint import load_config, load_loop_config
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.ddpg.config import DDPGConfig
from mjxcath.algos.ddpg.losses import compute_actor_loss, compute_critic_loss, polyak, target_value
from mjxcath.algos.ddpg.networks import Networks, make_networks
from mjxcath.algos.logging import ProgressFn
from mjxcath.algos.networks import NetworkConfig, dummy_obs
from mjxcath.algos.optim import make_optimizer
from mjxcath.envs.base import Env, State

PyTree = Any
ALGO = "ddpg"

#: Metrics of the actor step (averaged over the steps that made one).
ACTOR_METRICS = ("actor_loss", "preact_abs", "saturated")

#: TrainState fields holding per-env data -> their env axis (split across devices when num_devices > 1).
DATA_PARALLEL_AXES: dict[str, int] = {"env_state": 0, "noise": 0, "stats": 0, "buffer": 1}


@struct.dataclass
class TrainState:
    """Everything training needs to continue exactly (a pytree of arrays; checkpointed whole)."""

    actor_params: PyTree
    critic_params: PyTree
    target_actor_params: PyTree
    target_critic_params: PyTree
    actor_opt_state: PyTree
    critic_opt_state: PyTree
    buffer: replay.ReplayBuffer
    env_state: State
    noise: jax.Array
    stats: acting.EpisodeStats
    rng: jax.Array
    env_steps: jax.Array
    iteration: jax.Array
    updates: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class Learner:
    """The static parts for one (env, config, num_envs): networks, optimisers, obs codec; pure training
    functions (``mjxcath.algos.loop.Learner``)."""

    env: Env
    config: DDPGConfig
    num_envs: int
    nets: Networks
    codec: acting.ObsCodec
    actor_opt: optax.GradientTransformation
    critic_opt: optax.GradientTransformation
    noise_scale: np.ndarray
    example_obs: PyTree
    name: str = ALGO

    @staticmethod
    def create(env: Env, config: DDPGConfig, num_envs: int) -> Learner:
        """Build the learner for ``env``, ``config`` and ``num_envs`` parallel envs."""
        config.check_loop(LoopConfig(num_envs=num_envs))
        hi = max(config.noise_std_max, config.noise_std)
        scale = (
            np.linspace(config.noise_std, hi, num_envs, dtype=np.float32)
            if num_envs > 1
            else np.full((1,), config.noise_std)
        )
        return Learner(
            env=env,
            config=config,
            num_envs=num_envs,
            nets=make_networks(config, env.action_size),
            codec=acting.make_obs_codec(env, config.replay_compact_pixels),
            actor_opt=make_optimizer(config.actor_lr, config.max_grad_norm),
            critic_opt=make_optimizer(config.critic_lr, config.max_grad_norm),
            noise_scale=scale.astype(np.float32),
            example_obs=acting.example_obs(env),
        )

    # the loop's contract
    @property
    def steps_per_iteration(self) -> int:
        """Env steps per training iteration (num_envs * unroll_length)."""
        return self.num_envs * self.config.unroll_length

    @property
    def data_parallel_axes(self) -> dict[str, int]:
        """``DATA_PARALLEL_AXES``."""
        return DATA_PARALLEL_AXES

    @property
    def policy_network(self) -> NetworkConfig:
        """The actor's architecture (the critic's encoder fields when shared)."""
        return self.nets.actor.config

    @property
    def policy_output_size(self) -> int:
        """The actor's output: one pre-tanh value per action."""
        return self.nets.action_size

    def policy_params(self, ts: TrainState) -> PyTree:
        """Params of the exported ``PolicyNetwork`` (actor with its or the critic's encoder)."""
        return self.nets.actor_full_params(ts.actor_params, ts.critic_params)

    # init
    def init(self, rng: jax.Array) -> TrainState:
        """Fresh training state: reset envs, init networks/targets/optimisers, empty replay."""
        k_env, k_actor, k_critic, rng = jax.random.split(rng, 4)
        env_state = acting.batched_reset(self.env, k_env, self.num_envs)
        obs0 = dummy_obs(None, self.example_obs)
        act0 = jnp.zeros((1, self.nets.action_size), jnp.float32)
        critic_params = self.nets.critic.init(k_critic, obs0, act0)
        actor_params = self.nets.actor.init(k_actor, obs0)
        if self.nets.shared_encoder:
            actor_params = {"params": {k: v for k, v in actor_params["params"].items() if k != "encoder"}}
        zeros = jnp.zeros((self.num_envs, self.nets.action_size), jnp.float32)
        row = acting.make_transition(self.codec, env_state, zeros, env_state)
        return TrainState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=actor_params,
            target_critic_params=critic_params,
            actor_opt_state=self.actor_opt.init(actor_params),
            critic_opt_state=self.critic_opt.init(critic_params),
            buffer=replay.replay_init(row, self.config.replay_rows(self.num_envs)),
            env_state=env_state,
            noise=zeros,
            stats=acting.init_episode_stats(env_state),
            rng=rng,
            env_steps=jnp.zeros((), jnp.int32),
            iteration=jnp.zeros((), jnp.int32),
            updates=jnp.zeros((), jnp.int32),
        )

    def fresh_start(self, ts: TrainState) -> TrainState:
        """A new run's state after ``init``: the actor (and its target) from ``config.init_actor``, the
        demonstrations of ``config.demos`` in the replay buffer and ``config.pretrain_updates`` gradient steps on
        them, when given (the loop calls this once, outside jit; a resumed run has its checkpoint instead)."""
        cfg = self.config
        if cfg.init_actor:
            try:
                actor = load_actor_params(
                    cfg.init_actor, self.policy_network, self.policy_output_size, ts.actor_params
                )
            except (OSError, ValueError) as exc:
                raise loop.StartError(f"cannot start the actor from {cfg.init_actor}: {exc}") from None
            ts = ts.replace(
                actor_params=actor,
                target_actor_params=jax.tree.map(jnp.copy, actor),
                actor_opt_state=self.actor_opt.init(actor),
            )
        if cfg.demos:
            try:
                rows = demos.buffer_rows(demos.load_demos(cfg.demos), self.env, self.codec, ts.buffer)
            except (OSError, ValueError) as exc:
                raise loop.StartError(
                    f"cannot start from the demonstrations {list(cfg.demos)}: {exc}"
                ) from None
            ts = ts.replace(buffer=jax.jit(replay.replay_insert, donate_argnums=0)(ts.buffer, rows))
        if cfg.pretrain_updates:
            keys = jax.random.split(jax.random.fold_in(ts.rng, 1), cfg.pretrain_updates)
            ts, _ = jax.jit(lambda ts, keys: jax.lax.scan(self.update, ts, keys))(ts, keys)
        return ts

    # acting
    def explore_action(
        self, ts: TrainState, env_state: State, noise: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """Exploratory actions and the new noise state. ``-> (actions (E, A), noise (E, A))``."""
        cfg = self.config
        k_noise, k_rand = jax.random.split(key)
        eps = jax.random.normal(k_noise, noise.shape, jnp.float32)
        scale = jnp.asarray(self.noise_scale)[:, None] * self.noise_schedule(ts.env_steps)
        if cfg.noise_type == "ou":
            noise = noise - cfg.ou_theta * noise * cfg.ou_dt + scale * math.sqrt(cfg.ou_dt) * eps
        else:
            noise = scale * eps
        mu = self.nets.policy(ts.actor_params, ts.critic_params, env_state.obs)
        action = jnp.clip(mu + noise, -1.0, 1.0)
        random = jax.random.uniform(k_rand, action.shape, jnp.float32, -1.0, 1.0)
        return jnp.where(ts.env_steps < cfg.warmup_steps, random, action), noise

    def noise_schedule(self, env_steps: jax.Array) -> jax.Array:
        """Factor on the noise scales: linear from 1 to ``noise_std_final / noise_std`` over
        ``noise_decay_steps`` env steps (1 without a schedule)."""
        cfg = self.config
        if cfg.noise_std_final is None or cfg.noise_decay_steps <= 0 or cfg.noise_std <= 0:
            return jnp.ones((), jnp.float32)
        frac = jnp.clip(env_steps.astype(jnp.float32) / cfg.noise_decay_steps, 0.0, 1.0)
        return 1.0 + frac * (cfg.noise_std_final / cfg.noise_std - 1.0)

    def value(self, ts: TrainState, obs: PyTree) -> jax.Array:
        """The first critic's ``Q(s, pi(s))`` of the deterministic policy. ``obs (B, ...) -> (B,)``: compared
        with evaluation returns (critic calibration)."""
        action = self.nets.policy(ts.actor_params, ts.critic_params, obs)
        return self.nets.q(ts.critic_params, obs, action)[:, 0] / self.config.reward_scale

    @property
    def discount(self) -> float:
        """The discount ``value`` estimates returns with."""
        return self.config.gamma

    def collect(self, ts: TrainState, key: jax.Array) -> tuple[TrainState, acting.Transition]:
        """``unroll_length`` steps of all envs. Returns the state and transitions ``(U, E, ...)``."""

        def body(carry: tuple[State, jax.Array, acting.EpisodeStats], k: jax.Array) -> tuple[Any, Any]:
            s, noise, stats = carry
            action, noise = self.explore_action(ts, s, noise, k)
            nxt = acting.batched_step(self.env, s, action)
            noise = noise * (1.0 - nxt.done)[:, None]  # OU restarts with each episode
            tr = acting.make_transition(self.codec, s, acting.applied_action(self.env, action), nxt)
            return (nxt, noise, acting.update_episode_stats(stats, nxt)), tr

        keys = jax.random.split(key, self.config.unroll_length)
        (env_state, noise, stats), traj = jax.lax.scan(body, (ts.env_state, ts.noise, ts.stats), keys)
        return ts.replace(env_state=env_state, noise=noise, stats=stats), traj

    # learning
    def update(self, ts: TrainState, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        """One gradient step on the critics; every ``actor_delay``-th one also on the actor and the targets."""
        cfg, nets = self.config, self.nets
        k_sample, k_aug, k_aug_next, k_smooth = jax.random.split(key, 4)
        batch, ret, discount = replay.replay_sample_nstep(
            ts.buffer, k_sample, cfg.batch_size, cfg.n_step, cfg.gamma
        )
        obs = augment.shift_observations(self.codec.decode(batch.obs), k_aug, cfg.augment_shift)
        next_obs = augment.shift_observations(
            self.codec.decode(batch.next_obs), k_aug_next, cfg.augment_shift
        )
        next_action = nets.policy(ts.target_actor_params, ts.target_critic_params, next_obs)
        next_q = target_value(
            lambda a: nets.q(ts.target_critic_params, next_obs, a),
            next_action,
            k_smooth,
            cfg.target_noise,
            cfg.target_noise_clip,
        )

        (c_loss, c_aux), c_grads = jax.value_and_grad(compute_critic_loss, has_aux=True)(
            ts.critic_params, obs, batch.action, cfg.reward_scale * ret, discount, next_q, nets.q
        )
        c_upd, critic_opt_state = self.critic_opt.update(c_grads, ts.critic_opt_state, ts.critic_params)
        critic_params = optax.apply_updates(ts.critic_params, c_upd)
        ts = ts.replace(
            critic_params=critic_params, critic_opt_state=critic_opt_state, updates=ts.updates + 1
        )

        def actor_step(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
            preact_fn = lambda p, o: nets.preact(p, ts.critic_params, o)
            (a_loss, a_aux), a_grads = jax.value_and_grad(compute_actor_loss, has_aux=True)(
                ts.actor_params, ts.critic_params, obs, preact_fn, nets.q, cfg.actor_preact_penalty
            )
            a_upd, actor_opt_state = self.actor_opt.update(a_grads, ts.actor_opt_state, ts.actor_params)
            actor_params = optax.apply_updates(ts.actor_params, a_upd)
            ts = ts.replace(
                actor_params=actor_params,
                actor_opt_state=actor_opt_state,
                target_actor_params=polyak(ts.target_actor_params, actor_params, cfg.tau),
                target_critic_params=polyak(ts.target_critic_params, ts.critic_params, cfg.tau),
            )
            return ts, {"actor_loss": a_loss, **a_aux, "actor_updates": jnp.ones((), jnp.float32)}

        if cfg.actor_delay == 1:
            ts, a_metrics = actor_step(ts)
        else:
            step, shapes = loop.trace_once(actor_step, ts)

            def no_actor_step(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
                return ts, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes[1])

            ts, a_metrics = jax.lax.cond(ts.updates % cfg.actor_delay == 0, step, no_actor_step, ts)
        return ts, {"critic_loss": c_loss, **c_aux, **a_metrics}

    def train_iteration(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array], jax.Array]:
        """Collect, insert into replay, and (once learning has started) ``config.updates(num_envs)`` updates.
        Returns the state, the update means (zeros without updates; ``updates``: their count) and a weight of 1
        if updates ran, else 0."""
        cfg = self.config
        rng, k_collect, k_update = jax.random.split(ts.rng, 3)
        ts, traj = self.collect(ts.replace(rng=rng), k_collect)
        ts = ts.replace(
            buffer=replay.replay_insert(ts.buffer, traj),
            env_steps=ts.env_steps + self.steps_per_iteration,
            iteration=ts.iteration + 1,
        )

        n_updates = cfg.updates(self.num_envs)

        def learn(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
            ts, m = jax.lax.scan(self.update, ts, jax.random.split(k_update, max(n_updates, 1)))
            # actor metrics: means over the steps that updated the actor (every actor_delay-th)
            n_actor = m.pop("actor_updates")
            actor = {k: (m.pop(k) * n_actor).sum() / jnp.maximum(n_actor.sum(), 1.0) for k in ACTOR_METRICS}
            means = jax.tree.map(jnp.mean, m) | actor
            return ts, means | {"updates": jnp.float32(n_updates)}

        learn_once, shapes = loop.trace_once(learn, ts)

        def skip(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
            return ts, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes[1])

        start = jnp.logical_and(ts.env_steps >= cfg.learning_starts, ts.buffer.size >= cfg.n_step)
        start = jnp.logical_and(start, n_updates > 0)
        ts, metrics = jax.lax.cond(start, learn_once, skip, ts)
        return ts, metrics, start.astype(jnp.float32)

    def train_chunk(
        self, ts: TrainState, num_iterations: jax.Array
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        """``num_iterations`` iterations (``loop.scan_chunk``): loss means over the updating iterations,
        ``train/updates`` their total, episode statistics since the previous chunk."""
        return loop.scan_chunk(self.train_iteration, ts, num_iterations, totals=("updates",))


def train(
    env: Env,
    config: DDPGConfig,
    loop_config: LoopConfig,
    *,
    run_dir: str | None = None,
    progress_fn: ProgressFn | None = None,
    eval_env: Env | None = None,
    resume: bool = False,
) -> tuple[PyTree, dict[str, float]]:
    """Train DDPG on ``env`` (unbatched; vmapped over ``loop_config.num_envs``) with ``mjxcath.algos.loop.train``.

    Returns:
      ``(policy_params, metrics)``: PolicyNetwork params of the final actor and the last reported metrics.
    """
    learner = Learner.create(env, config, loop_config.num_envs)
    return loop.train(
        learner, loop_config, run_dir=run_dir, progress_fn=progress_fn, eval_env=eval_env, resume=resume
    )


def run_learner(run_dir: str, env: Env) -> Learner:
    """The learner of the run in ``run_dir`` (its saved config) on ``env``."""
    _, cfg = load_config(run_dir, DDPGConfig)
    assert isinstance(cfg, DDPGConfig)
    return Learner.create(env, cfg, load_loop_config(run_dir).num_envs)


def restore_learner(run_dir: str, env: Env, step: int | None = None) -> tuple[Learner, TrainState]:
    """``(learner, train_state)`` of checkpoint ``step`` (default newest) of ``run_dir``."""
    learner = run_learner(run_dir, env)
    return learner, loop.restore_state(learner, run_dir, step)


def restore_policy(run_dir: str, env: Env, step: int | None = None) -> tuple[NetworkConfig, PyTree, int]:
    """``(network_config, policy_params, output_size)`` of checkpoint ``step`` (default newest)."""
    return loop.restore_policy(run_learner(run_dir, env), run_dir, step)
