"""DDPG (deterministic tanh actor, Q critic, Polyak target networks) for thousands of parallel envs.

One training iteration (``train_iteration``) is a pure function of the ``TrainState`` pytree:
  1. every env takes ``unroll_length`` steps with the actor + exploration noise (Gaussian or
     Ornstein-Uhlenbeck, independent per env; uniform random actions for the first ``warmup_steps`` steps);
  2. the transitions are written to a device ring buffer (``replay``), as render states when
     ``replay_compact_pixels`` and the env has ``render_from_state``;
  3. ``updates_per_iteration`` gradient steps on sampled (optionally n-step) batches: critic, then actor,
     then Polyak averaging of both targets.
``train_chunk`` scans iterations on device; the host loop in ``train`` only logs, evaluates and checkpoints.
Bootstrapping: truncated episodes bootstrap from ``info["final_obs"]``; terminated ones do not.
The full state (params, targets, optimiser states, replay, env states, noise, rngs, counters) is
checkpointed, so a killed run resumes to the same final parameters as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from mjxcath.algos import acting, replay, sharding
from mjxcath.algos.checkpoint import Checkpointer, load_config, save_config
from mjxcath.algos.config import TrainConfig
from mjxcath.algos.evaluation import make_evaluator
from mjxcath.algos.export import export_policy
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, QNetwork, dummy_obs
from mjxcath.envs.base import Env, State

PyTree = Any
ALGO = "ddpg"
SATURATED_PREACT = 3.0
"""|pre-tanh| above which an actor output counts as saturated (tanh'(3) = 0.0099): ``train/saturated`` and
``scripts/inspect_policy.py``."""


@dataclasses.dataclass(frozen=True)
class DDPGConfig(TrainConfig):
    """DDPG hyper-parameters; seed, budget, devices, evaluation and checkpoints: ``TrainConfig``. Step counts are
    env steps summed over all parallel envs."""

    unroll_length: int = 1
    """Env steps per env per training iteration."""
    updates_per_iteration: int = 8
    """Gradient steps per training iteration (8: the setting of every GPU run in docs/RESULTS.md; 1 gives about
    577 updates in the paper's 600k steps at 1024 envs, learning starting after 10k)."""
    batch_size: int = 1024
    """Transitions per gradient step (tens of thousands are fine on a GPU)."""
    replay_size: int = 1_000_000
    """Replay capacity in transitions (rounded down to a multiple of num_envs)."""
    replay_compact_pixels: bool = True
    """For pixel envs with ``render_from_state``: store render states, re-render sampled batches."""
    warmup_steps: int = 10_000
    """Env steps with uniform random actions at the start."""
    learning_starts: int = 10_000
    """Env steps before the first gradient step."""
    gamma: float = 0.99
    """Discount."""
    n_step: int = 1
    """n of n-step returns (1 = one-step TD)."""
    tau: float = 0.005
    """Polyak factor: target <- (1 - tau) target + tau online."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critic."""
    max_grad_norm: float = 0.0
    """Global gradient-norm clip (0 = off)."""
    actor_preact_penalty: float = 0.0
    """Coefficient c of ``c * mean(sum(u^2))`` over the actor's pre-tanh outputs u, added to its loss (0 = off):
    keeps the actor inside tanh's range where the critic's gradient still reaches it (docs/RESULTS.md: a
    saturated actor at |u| ~ 43 never recovered)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this in the critic target."""
    noise_type: str = "gaussian"
    """Exploration noise: gaussian | ou (Ornstein-Uhlenbeck, reset at episode ends)."""
    noise_std: float = 0.1
    """Noise scale (Gaussian std, or OU sigma) of env 0."""
    noise_std_max: float = 0.0
    """If > noise_std: per-env noise scales spread linearly from noise_std (env 0) to this (last env)."""
    ou_theta: float = 0.15
    """OU mean-reversion rate."""
    ou_dt: float = 0.01
    """OU time step."""
    shared_encoder: bool = False
    """Actor uses the critic's encoder (no actor gradient into it); otherwise separate encoders."""
    actor_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Actor architecture (its encoder fields are replaced by the critic's when shared_encoder)."""
    critic_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Critic architecture."""
    log_every: int = 10_000
    """Env steps between logs (one jitted call covers this many steps)."""
    eval_every: int = 50_000
    """Env steps between evaluations (0 = only at the end)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.noise_type not in ("gaussian", "ou"):
            raise ValueError(f"noise_type must be 'gaussian' or 'ou', got {self.noise_type!r}")
        if self.n_step < 1 or self.unroll_length < 1:
            raise ValueError("n_step and unroll_length must be >= 1")
        if not self.actor_preact_penalty >= 0.0:  # also rejects NaN
            raise ValueError(f"actor_preact_penalty must be >= 0 (0 = off), got {self.actor_preact_penalty}")

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per training iteration (num_envs * unroll_length)."""
        return self.num_envs * self.unroll_length

    @property
    def num_iterations(self) -> int:
        """Training iterations for total_steps."""
        return max(1, math.ceil(self.total_steps / self.steps_per_iteration))

    @property
    def replay_rows(self) -> int:
        """Rows T of the time-major replay buffer (T * num_envs transitions)."""
        return max(self.replay_size // self.num_envs, self.unroll_length, self.n_step + 1)

    def every_iterations(self, steps: int) -> int:
        """An env-step interval in whole iterations (>= 1)."""
        return max(1, round(steps / self.steps_per_iteration))


CONFIG_CLASS = DDPGConfig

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


@dataclasses.dataclass(frozen=True, eq=False)
class Networks:
    """The DDPG networks and their apply functions (built once per env/config)."""

    actor: PolicyNetwork
    critic: QNetwork
    action_size: int
    shared_encoder: bool

    def actor_full_params(self, actor_params: PyTree, critic_params: PyTree) -> PyTree:
        """PolicyNetwork params; a shared encoder is taken from the critic (gradient stopped)."""
        if not self.shared_encoder or "encoder" not in critic_params["params"]:
            return actor_params  # separate encoders, or a parameter-free (identity) encoder
        enc = jax.lax.stop_gradient(critic_params["params"]["encoder"])
        return {"params": {**actor_params["params"], "encoder": enc}}

    def preact(self, actor_params: PyTree, critic_params: PyTree, obs: PyTree) -> jax.Array:
        """The actor's outputs before the tanh. ``obs (B, ...) -> (B, A)``."""
        return self.actor.apply(self.actor_full_params(actor_params, critic_params), obs)

    def policy(self, actor_params: PyTree, critic_params: PyTree, obs: PyTree) -> jax.Array:
        """Deterministic actions ``tanh(actor(obs))``. ``obs (B, ...) -> (B, A)``."""
        return jnp.tanh(self.preact(actor_params, critic_params, obs))

    def q(self, critic_params: PyTree, obs: PyTree, action: jax.Array) -> jax.Array:
        """Q values. ``obs (B, ...), action (B, A) -> (B,)``."""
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
        )
    return Networks(
        PolicyNetwork(actor_cfg, action_size),
        QNetwork(config.critic_network),
        action_size,
        config.shared_encoder,
    )


# ------------------------------------------------------------------------------------------------------------
# Losses


def compute_critic_loss(
    critic_params: PyTree,
    obs: PyTree,
    action: jax.Array,
    ret: jax.Array,
    discount: jax.Array,
    next_q: jax.Array,
    q_fn: Callable[[PyTree, PyTree, jax.Array], jax.Array],
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Mean squared TD error ``mean((Q(s, a) - y)^2)``, ``y = stop_grad(ret + discount * next_q)``.

    Args:
      critic_params: online critic params.
      obs: observations ``(B, ...)``; action: ``(B, A)``.
      ret: (n-step) discounted reward sum ``(B,)``; discount: ``gamma^m * (1 - terminated)`` ``(B,)``.
      next_q: ``Q_target(s', pi_target(s'))`` ``(B,)``.
      q_fn: ``q_fn(params, obs (B, ...), action (B, A)) -> (B,)``.
    Returns:
      ``(loss (), {"q": mean Q (), "target_q": mean y ()})``.
    """
    target = jax.lax.stop_gradient(ret + discount * next_q)
    q = q_fn(critic_params, obs, action)
    return jnp.mean((q - target) ** 2), {"q": q.mean(), "target_q": target.mean()}


def compute_actor_loss(
    actor_params: PyTree,
    critic_params: PyTree,
    obs: PyTree,
    preact_fn: Callable[[PyTree, PyTree], jax.Array],
    q_fn: Callable[[PyTree, PyTree, jax.Array], jax.Array],
    preact_penalty: float = 0.0,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Deterministic policy-gradient loss ``-mean(Q(s, tanh(u))) + preact_penalty * mean(sum(u^2))``, ``u`` the
    actor's pre-tanh output (gradient w.r.t. the actor only).

    Args:
      actor_params, critic_params: params; obs: ``(B, ...)``.
      preact_fn: ``preact_fn(actor_params, obs (B, ...)) -> u (B, A)``; actions are ``tanh(u)``.
      q_fn: ``q_fn(critic_params, obs (B, ...), action (B, A)) -> (B,)``.
      preact_penalty: coefficient of the pre-tanh penalty (0 = plain DDPG).
    Returns:
      ``(loss (), {"preact_abs": mean |u| (), "saturated": share of |u| > 3, where tanh' < 0.01 ()})``.
    """
    u = preact_fn(actor_params, obs)
    loss = -jnp.mean(q_fn(critic_params, obs, jnp.tanh(u)))
    if preact_penalty:
        loss = loss + preact_penalty * jnp.mean(jnp.sum(u**2, axis=-1))
    u = jax.lax.stop_gradient(u)
    return loss, {"preact_abs": jnp.mean(jnp.abs(u)), "saturated": jnp.mean(jnp.abs(u) > SATURATED_PREACT)}


def polyak(target: PyTree, online: PyTree, tau: float) -> PyTree:
    """``(1 - tau) * target + tau * online`` leaf by leaf."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


# ------------------------------------------------------------------------------------------------------------
# Training state and iteration


def _optimizer(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    opt = optax.adam(lr)
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), opt) if max_grad_norm > 0 else opt


@dataclasses.dataclass(frozen=True, eq=False)
class Learner:
    """The static parts for one (env, config): networks, optimisers, obs codec; pure training functions."""

    env: Env
    config: DDPGConfig
    nets: Networks
    codec: acting.ObsCodec
    actor_opt: optax.GradientTransformation
    critic_opt: optax.GradientTransformation
    noise_scale: np.ndarray

    @staticmethod
    def create(env: Env, config: DDPGConfig) -> Learner:
        """Build the learner for ``env`` and ``config``."""
        e = config.num_envs
        hi = max(config.noise_std_max, config.noise_std)
        scale = (
            np.linspace(config.noise_std, hi, e, dtype=np.float32)
            if e > 1
            else np.full((1,), config.noise_std)
        )
        return Learner(
            env=env,
            config=config,
            nets=make_networks(config, env.action_size),
            codec=acting.make_obs_codec(env, config.replay_compact_pixels),
            actor_opt=_optimizer(config.actor_lr, config.max_grad_norm),
            critic_opt=_optimizer(config.critic_lr, config.max_grad_norm),
            noise_scale=scale.astype(np.float32),
        )

    # init
    def init(self, rng: jax.Array) -> TrainState:
        """Fresh training state: reset envs, init networks/targets/optimisers, empty replay."""
        cfg = self.config
        k_env, k_actor, k_critic, rng = jax.random.split(rng, 4)
        env_state = acting.batched_reset(self.env, k_env, cfg.num_envs)
        example = jax.tree.map(lambda x: x[0], env_state.obs)
        obs0 = dummy_obs(None, example)
        act0 = jnp.zeros((1, self.nets.action_size), jnp.float32)
        critic_params = self.nets.critic.init(k_critic, obs0, act0)
        actor_params = self.nets.actor.init(k_actor, obs0)
        if self.nets.shared_encoder:
            actor_params = {"params": {k: v for k, v in actor_params["params"].items() if k != "encoder"}}
        row = self._transition_row(env_state)
        return TrainState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=actor_params,
            target_critic_params=critic_params,
            actor_opt_state=self.actor_opt.init(actor_params),
            critic_opt_state=self.critic_opt.init(critic_params),
            buffer=replay.replay_init(row, cfg.replay_rows),
            env_state=env_state,
            noise=jnp.zeros((cfg.num_envs, self.nets.action_size), jnp.float32),
            stats=acting.init_episode_stats(env_state),
            rng=rng,
            env_steps=jnp.zeros((), jnp.int32),
            iteration=jnp.zeros((), jnp.int32),
        )

    def _transition_row(self, env_state: State) -> acting.Transition:
        zeros = jnp.zeros((self.config.num_envs, self.nets.action_size), jnp.float32)
        return acting.make_transition(self.codec, env_state, zeros, env_state)

    # acting
    def explore_action(
        self, ts: TrainState, env_state: State, noise: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """Exploratory actions and the new noise state. ``-> (actions (E, A), noise (E, A))``."""
        cfg = self.config
        k_noise, k_rand = jax.random.split(key)
        eps = jax.random.normal(k_noise, noise.shape, jnp.float32)
        scale = jnp.asarray(self.noise_scale)[:, None]
        if cfg.noise_type == "ou":
            noise = noise - cfg.ou_theta * noise * cfg.ou_dt + scale * math.sqrt(cfg.ou_dt) * eps
        else:
            noise = scale * eps
        mu = self.nets.policy(ts.actor_params, ts.critic_params, env_state.obs)
        action = jnp.clip(mu + noise, -1.0, 1.0)
        random = jax.random.uniform(k_rand, action.shape, jnp.float32, -1.0, 1.0)
        return jnp.where(ts.env_steps < cfg.warmup_steps, random, action), noise

    def collect(self, ts: TrainState, key: jax.Array) -> tuple[TrainState, acting.Transition]:
        """``unroll_length`` steps of all envs. Returns the state and transitions ``(U, E, ...)``."""

        def body(carry: tuple[State, jax.Array, acting.EpisodeStats], k: jax.Array) -> tuple[Any, Any]:
            s, noise, stats = carry
            action, noise = self.explore_action(ts, s, noise, k)
            nxt = acting.batched_step(self.env, s, action)
            noise = noise * (1.0 - nxt.done)[:, None]  # OU restarts with each episode
            tr = acting.make_transition(self.codec, s, action, nxt)
            return (nxt, noise, acting.update_episode_stats(stats, nxt)), tr

        keys = jax.random.split(key, self.config.unroll_length)
        (env_state, noise, stats), traj = jax.lax.scan(body, (ts.env_state, ts.noise, ts.stats), keys)
        return ts.replace(env_state=env_state, noise=noise, stats=stats), traj

    # learning
    def update(self, ts: TrainState, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
        """One gradient step on the critic, then the actor, then the targets."""
        cfg, nets = self.config, self.nets
        batch, ret, discount = replay.replay_sample_nstep(
            ts.buffer, key, cfg.batch_size, cfg.n_step, cfg.gamma
        )
        obs = self.codec.decode(batch.obs)
        next_obs = self.codec.decode(batch.next_obs)
        next_action = nets.policy(ts.target_actor_params, ts.target_critic_params, next_obs)
        next_q = nets.q(ts.target_critic_params, next_obs, next_action)

        (c_loss, c_aux), c_grads = jax.value_and_grad(compute_critic_loss, has_aux=True)(
            ts.critic_params, obs, batch.action, cfg.reward_scale * ret, discount, next_q, nets.q
        )
        c_upd, critic_opt_state = self.critic_opt.update(c_grads, ts.critic_opt_state, ts.critic_params)
        critic_params = optax.apply_updates(ts.critic_params, c_upd)

        preact_fn = lambda p, o: nets.preact(p, critic_params, o)
        (a_loss, a_aux), a_grads = jax.value_and_grad(compute_actor_loss, has_aux=True)(
            ts.actor_params, critic_params, obs, preact_fn, nets.q, cfg.actor_preact_penalty
        )
        a_upd, actor_opt_state = self.actor_opt.update(a_grads, ts.actor_opt_state, ts.actor_params)
        actor_params = optax.apply_updates(ts.actor_params, a_upd)

        ts = ts.replace(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            target_actor_params=polyak(ts.target_actor_params, actor_params, cfg.tau),
            target_critic_params=polyak(ts.target_critic_params, critic_params, cfg.tau),
        )
        return ts, {"critic_loss": c_loss, "actor_loss": a_loss, **c_aux, **a_aux}

    def train_iteration(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """Collect, insert into replay, and (once learning has started) ``updates_per_iteration`` updates."""
        cfg = self.config
        rng, k_collect, k_update = jax.random.split(ts.rng, 3)
        ts, traj = self.collect(ts.replace(rng=rng), k_collect)
        ts = ts.replace(
            buffer=replay.replay_insert(ts.buffer, traj),
            env_steps=ts.env_steps + cfg.steps_per_iteration,
            iteration=ts.iteration + 1,
        )

        def learn(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
            ts, m = jax.lax.scan(self.update, ts, jax.random.split(k_update, cfg.updates_per_iteration))
            return ts, jax.tree.map(jnp.mean, m) | {"updates": jnp.float32(cfg.updates_per_iteration)}

        def skip(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
            shapes = jax.eval_shape(learn, ts)[1]
            return ts, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

        start = jnp.logical_and(ts.env_steps >= cfg.learning_starts, ts.buffer.size >= cfg.n_step)
        return jax.lax.cond(start, learn, skip, ts)

    def train_chunk(
        self, ts: TrainState, num_iterations: jax.Array
    ) -> tuple[TrainState, dict[str, jax.Array]]:
        """``num_iterations`` (a traced int, so chunks of any length share one compilation) iterations on
        device; returns ``train/*`` metrics (loss means over the updating iterations, episode statistics since
        the previous chunk) and resets the episode aggregates."""
        shapes = jax.eval_shape(self.train_iteration, ts)[1]
        zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, jnp.float32), shapes)

        def body(_: jax.Array, carry: tuple[TrainState, dict[str, jax.Array], jax.Array]) -> Any:
            ts, acc, n_upd = carry
            ts, m = self.train_iteration(ts)
            acc = jax.tree.map(lambda a, v: a + v.astype(jnp.float32), acc, m)
            return ts, acc, n_upd + (m["updates"] > 0).astype(jnp.float32)

        ts, acc, n_upd = jax.lax.fori_loop(0, num_iterations, body, (ts, zeros, jnp.zeros((), jnp.float32)))
        metrics = {f"train/{k}": v / jnp.maximum(n_upd, 1.0) for k, v in acc.items() if k != "updates"}
        metrics["train/updates"] = acc["updates"]
        metrics |= acting.summarize_episode_stats(ts.stats, "train/")
        return ts.replace(stats=acting.reset_episode_aggregates(ts.stats)), metrics

    def policy_params(self, ts: TrainState) -> PyTree:
        """Params of the exported ``PolicyNetwork`` (actor with its or the critic's encoder)."""
        return self.nets.actor_full_params(ts.actor_params, ts.critic_params)

    def policy_apply(self, params: PyTree, obs: PyTree) -> jax.Array:
        """Deterministic action from exported policy params. ``obs (B, ...) -> (B, A)``."""
        return jnp.tanh(self.nets.actor.apply(params, obs))


# ------------------------------------------------------------------------------------------------------------
# Host loop


def _example_obs(env: Env) -> PyTree:
    return jax.tree.map(np.asarray, jax.jit(env.reset)(jax.random.PRNGKey(0)).obs)


def train(
    env: Env,
    config: DDPGConfig,
    *,
    run_dir: str | None = None,
    progress_fn: Callable[[int, Mapping[str, Any]], None] | None = None,
    eval_env: Env | None = None,
    resume: bool = False,
) -> tuple[PyTree, dict[str, float]]:
    """Train DDPG on ``env`` (unbatched Env; vmapped here) for ``config.total_steps`` env steps.

    Args:
      env: training env.
      config: hyper-parameters.
      run_dir: where ``config.json``, ``checkpoints/`` and ``policy.npz`` go (None = nothing written).
      progress_fn: ``progress_fn(env_steps, metrics)`` called with ``train/*`` and
        ``eval/*`` metrics.
      eval_env: env for deterministic evaluation (default ``env``).
      resume: continue from the newest checkpoint in ``run_dir`` if there is one.
    Returns:
      ``(policy_params, metrics)``: PolicyNetwork params of the final actor and the last logged metrics.
    """
    learner = Learner.create(env, config)
    cfg = config
    ts = jax.jit(learner.init)(jax.random.PRNGKey(cfg.seed))
    num_devices = sharding.resolve_num_devices(cfg.num_devices)
    # data parallel: env axis split across devices, the rest replicated (None: the plain single-device path)
    ts, out_shardings = sharding.data_parallel(
        ts, num_devices, cfg.num_envs, DATA_PARALLEL_AXES, always=cfg.mesh_always
    )
    ckpt = None
    if run_dir is not None:
        save_config(run_dir, cfg, ALGO)
        ckpt = Checkpointer(run_dir, max_to_keep=cfg.checkpoints_to_keep)
        if resume and ckpt.latest_step() is not None:
            ts = ckpt.restore(ts)
    # init shares arrays between params and targets: give every leaf its own buffer, so donation works
    ts = sharding.distinct_buffers(ts, out_shardings)
    evaluator = (
        make_evaluator(eval_env or env, learner.policy_apply, cfg.eval_episodes, cfg.eval_max_steps)
        if cfg.eval_episodes > 0
        else None
    )
    jit_kw = {} if out_shardings is None else {"out_shardings": out_shardings}
    chunk_fn = jax.jit(learner.train_chunk, donate_argnums=0, **jit_kw)

    total = cfg.num_iterations
    log_k = cfg.every_iterations(cfg.log_every)
    eval_k = cfg.every_iterations(cfg.eval_every) if cfg.eval_every > 0 else total
    ckpt_k = cfg.every_iterations(cfg.checkpoint_every) if cfg.checkpoint_every > 0 else total
    it = int(ts.iteration)
    metrics: dict[str, float] = {}

    def run_eval(ts: TrainState, it: int) -> None:
        if evaluator is None:
            return
        key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 1), it)
        em = {k: float(v) for k, v in evaluator(learner.policy_params(ts), key).items()}
        metrics.update(em)
        if progress_fn is not None:
            progress_fn(it * cfg.steps_per_iteration, em)

    already_complete = it >= total  # a resumed run that had finished: no final chunk exports the policy

    def export(ts: TrainState) -> None:
        export_policy(
            os.path.join(run_dir, "policy.npz"),
            learner.nets.actor.config,
            jax.device_get(learner.policy_params(ts)),
            env.action_size,
            _example_obs(env),
        )

    while it < total:
        # chunks end at every log/eval/checkpoint boundary (resumed runs take the same chunks)
        nxt = min(total, *(((it // k) + 1) * k for k in (log_k, eval_k, ckpt_k)))
        ts, m = chunk_fn(ts, jnp.int32(nxt - it))
        it = nxt
        tm = {k: float(v) for k, v in m.items()}
        metrics.update(tm)
        if progress_fn is not None and (it % log_k == 0 or it == total):
            progress_fn(it * cfg.steps_per_iteration, tm)
        if it % eval_k == 0 or it == total:
            run_eval(ts, it)
        if ckpt is not None and (it % ckpt_k == 0 or it == total):
            if it == total:  # the policy first: the final checkpoint (replay included) can take a while
                export(ts)
            ckpt.save(it * cfg.steps_per_iteration, ts)

    params = jax.device_get(learner.policy_params(ts))
    if ckpt is not None:
        ckpt.close()
        if already_complete:
            export(ts)
    return params, metrics


def restore_policy(run_dir: str, env: Env, step: int | None = None) -> tuple[NetworkConfig, PyTree, int]:
    """``(network_config, policy_params, output_size)`` of checkpoint ``step`` (default newest)."""
    _, cfg = load_config(run_dir, DDPGConfig)
    assert isinstance(cfg, DDPGConfig)
    learner = Learner.create(env, cfg)
    # a single-device target, so checkpoints written with any num_devices restore here
    abstract = sharding.on_default_device(jax.eval_shape(learner.init, jax.random.PRNGKey(cfg.seed)))
    ckpt = Checkpointer(run_dir, max_to_keep=None)
    try:
        ts = ckpt.restore(abstract, step)
    finally:
        ckpt.close()
    return learner.nets.actor.config, jax.device_get(learner.policy_params(ts)), env.action_size
