"""Proximal Policy Optimisation (PPO) on mjxcath envs, fully on device.

Brax's PPO building blocks (``NormalTanhDistribution``, ``running_statistics``, ``PPONetworks`` /
``FeedForwardNetwork`` containers, so ``brax.training.agents.ppo.networks.make_inference_fn`` works on our
params) run inside our own jitted training iteration. Brax's ``ppo.train`` is not used: brax 0.14.2 calls
``jax.device_put_replicated``, which jax >= 0.10 removed.

One training iteration (``train_iteration``, jitted once) does, for ``num_envs`` vectorised envs:

1. unroll ``unroll_length`` steps with the stochastic policy (``rollout``), recording ``V(obs_t)`` and the
   value of the true next observation (``info["final_obs"]`` after a done step, because the env auto-resets);
2. computes GAE (``compute_gae``), bootstrapping on time-out (truncation) but not on termination;
3. updates the running observation statistics (state observations only; images are scaled by the encoder);
4. runs ``num_epochs`` passes of ``num_minibatches`` clipped-surrogate updates (``compute_loss``).

The host loop (``train``) only logs, evaluates, checkpoints and exports; the whole training state is one
pytree (``TrainState``), so a checkpointed run resumes exactly.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training import distribution
from brax.training import networks as brax_networks
from brax.training.acme import running_statistics
from brax.training.agents.ppo import networks as brax_ppo_networks
from flax import struct

from mjxcath.algos import acting, checkpoint, evaluation, export, sharding
from mjxcath.algos import logging as algo_logging
from mjxcath.algos import networks as shared_networks
from mjxcath.algos.config import TrainConfig
from mjxcath.algos.logging import ProgressFn
from mjxcath.algos.networks import NetworkConfig
from mjxcath.envs.base import Env, Observation, State

ALGO = "ppo"
Params = Any
Metrics = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class PPOConfig(TrainConfig):
    """PPO hyper-parameters (defaults follow the paper: lr 3e-4, 600k steps, NatureCNN from images); seed,
    budget, devices, evaluation and checkpoints: ``TrainConfig``."""

    num_envs: int = 256
    """Vectorised environments stepped together."""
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
    clipping_epsilon: float = 0.2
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
    """Running mean/std normalisation of state (float vector) observations; images are never normalised."""
    policy_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Policy architecture (NatureCNN for images, as DDPG's actor); outputs ``2 * action_size`` logits."""
    value_network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)
    """Value architecture (its own encoder)."""
    init_noise_std: float = 1.0
    """Initial std of the pre-tanh Gaussian (softplus offset of the std logits at init)."""

    @property
    def batch_size(self) -> int:
        """Transitions collected per iteration."""
        return self.num_envs * self.unroll_length

    @property
    def minibatch_size(self) -> int:
        """Transitions per gradient step."""
        return self.batch_size // self.num_minibatches

    @property
    def num_iterations(self) -> int:
        """Training iterations needed to reach ``total_steps``."""
        return max(1, math.ceil(self.total_steps / self.batch_size))

    def __post_init__(self) -> None:
        super().__post_init__()
        if min(self.unroll_length, self.num_minibatches, self.num_epochs) < 1:
            raise ValueError("unroll_length, num_minibatches and num_epochs must be >= 1")
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"num_envs * unroll_length = {self.batch_size} is not divisible by "
                f"num_minibatches = {self.num_minibatches}"
            )


CONFIG_CLASS = PPOConfig

#: TrainState fields holding per-env data -> their env axis (split across devices when num_devices > 1).
DATA_PARALLEL_AXES: dict[str, int] = {"env_state": 0, "stats": 0}


# -------------------------------------------------------------------------------------------------------
# Observations and networks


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


def make_networks(
    observation_shape: Any, action_size: int, config: PPOConfig, example_obs: Observation | None = None
) -> brax_ppo_networks.PPONetworks:
    """Policy and value networks (shared ``mjxcath.algos.networks`` modules) behind brax's interface.

    ``policy_network.apply(normalizer, params, obs) -> (..., 2 * action_size)`` logits ``[loc, std_raw]``
    of a tanh-squashed Gaussian (``brax.training.distribution.NormalTanhDistribution``:
    ``std = softplus(std_raw) + 1e-3``); ``value_network.apply(normalizer, params, obs) -> (...,)``.
    ``normalizer`` is the running statistics of the state part (see ``normalize_obs``). ``example_obs``
    (one unbatched obs) fixes leaf dtypes; without it a leaf named ``pixels`` or of rank >= 3 is an image.
    """
    dist = distribution.NormalTanhDistribution(event_size=action_size)
    # softplus(b) + min_std = init_noise_std where the head's kernel is ~0 (small init).
    std_bias = math.log(math.expm1(max(config.init_noise_std - 1e-3, 1e-4)))
    policy_module = shared_networks.PolicyNetwork(config.policy_network, dist.param_size)
    value_module = shared_networks.ValueNetwork(config.value_network)
    dummy = _dummy_obs(observation_shape, example_obs)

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


def _dummy_obs(observation_shape: Any, example_obs: Observation | None) -> Observation:
    """A batch-of-one zero observation; uint8 for image leaves (``pixels`` or rank >= 3) unless given."""
    if example_obs is not None:
        return shared_networks.dummy_obs(observation_shape, example_obs)

    def one(key: str | None, shape: Sequence[int]) -> jax.Array:
        image = key == "pixels" or len(shape) >= 3
        return jnp.zeros((1, *shape), jnp.uint8 if image else jnp.float32)

    if isinstance(observation_shape, Mapping):
        return {k: one(k, s) for k, s in observation_shape.items()}
    return one(None, observation_shape)


def deterministic_action(
    networks: brax_ppo_networks.PPONetworks, normalizer: Any, policy_params: Params, obs: Observation
) -> jax.Array:
    """Mode of the policy, ``tanh(loc)``: ``obs (..., *obs_shape) -> (..., action_size)`` in [-1, 1]."""
    logits = networks.policy_network.apply(normalizer, policy_params, obs)
    return networks.parametric_action_distribution.mode(logits)


# -------------------------------------------------------------------------------------------------------
# GAE and loss


def termination_of(state: State) -> jax.Array:
    """1.0 where an episode ended by termination (no bootstrap); time-outs are not terminations."""
    if "terminated" in state.info:
        return state.info["terminated"].astype(jnp.float32) * state.done
    return state.done * (1.0 - state.info["truncation"].astype(jnp.float32))


def compute_gae(
    rewards: jax.Array,
    values: jax.Array,
    next_values: jax.Array,
    termination: jax.Array,
    done: jax.Array,
    discount: float,
    lambda_: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation with truncation bootstrapping.

    All inputs are ``[T, B]``. ``next_values[t]`` is the value of the true next observation of transition
    ``t`` (``V(final_obs)`` when ``done[t]``), so a truncated step bootstraps on the ended episode's last
    observation; a terminated step does not (``termination[t] = 1``); ``done[t]`` cuts the recursion:

        delta_t = r_t + discount * (1 - termination_t) * next_values_t - values_t
        A_t = delta_t + discount * lambda_ * (1 - done_t) * A_{t+1},   A_T = 0.

    Returns:
      ``(advantages, returns)``, both ``[T, B]``, with ``returns = advantages + values``.
    """
    deltas = rewards + discount * (1.0 - termination) * next_values - values

    def backward(acc: jax.Array, x: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        delta, d = x
        acc = delta + discount * lambda_ * (1.0 - d) * acc
        return acc, acc

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(values[0]), (deltas, done), reverse=True)
    advantages = jax.lax.stop_gradient(advantages)
    return advantages, jax.lax.stop_gradient(advantages + values)


@struct.dataclass
class Batch:
    """Transitions for the update; leading dims ``[N]`` (flattened) or ``[T, B]``."""

    obs: Observation
    raw_action: jax.Array
    log_prob: jax.Array
    advantages: jax.Array
    returns: jax.Array


def compute_loss(
    params: PPOParams,
    normalizer: Any,
    batch: Batch,
    rng: jax.Array,
    networks: brax_ppo_networks.PPONetworks,
    config: PPOConfig,
) -> tuple[jax.Array, Metrics]:
    """Clipped-surrogate PPO loss on a minibatch (leading dim ``[M]``); returns ``(loss, metrics)``."""
    dist = networks.parametric_action_distribution
    logits = networks.policy_network.apply(normalizer, params.policy, batch.obs)
    values = networks.value_network.apply(normalizer, params.value, batch.obs)
    log_prob = dist.log_prob(logits, batch.raw_action)
    advantages = batch.advantages
    if config.normalize_advantage:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    ratio = jnp.exp(log_prob - batch.log_prob)
    clipped = jnp.clip(ratio, 1.0 - config.clipping_epsilon, 1.0 + config.clipping_epsilon)
    policy_loss = -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))
    v_loss = 0.5 * config.vf_coefficient * jnp.mean(jnp.square(batch.returns - values))
    entropy = jnp.mean(dist.entropy(logits, rng))
    entropy_loss = -config.entropy_cost * entropy
    total = policy_loss + v_loss + entropy_loss
    return total, {
        "total_loss": total,
        "policy_loss": policy_loss,
        "v_loss": v_loss,
        "entropy_loss": entropy_loss,
        "entropy": entropy,
        "approx_kl": jnp.mean((ratio - 1.0) - (log_prob - batch.log_prob)),
        "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > config.clipping_epsilon).astype(jnp.float32)),
        "policy_std": jnp.mean(dist.create_dist(logits).scale),
    }


# -------------------------------------------------------------------------------------------------------
# Training state and one jitted iteration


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


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Adam with optional global-norm clipping."""
    adam = optax.adam(config.learning_rate)
    if config.max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)
    return adam


def init_train_state(
    env: Env,
    networks: brax_ppo_networks.PPONetworks,
    config: PPOConfig,
    optimizer: optax.GradientTransformation,
) -> TrainState:
    """Fresh training state for ``config.seed``: initialised networks and ``num_envs`` reset envs."""
    key = jax.random.PRNGKey(config.seed)
    key, k_pol, k_val, k_env = jax.random.split(key, 4)
    params = PPOParams(policy=networks.policy_network.init(k_pol), value=networks.value_network.init(k_val))
    env_state = jax.jit(acting.batched_reset, static_argnums=(0, 2))(env, k_env, config.num_envs)
    return TrainState(
        params=params,
        opt_state=optimizer.init(params),
        normalizer=init_normalizer(env.observation_shape),
        env_state=env_state,
        stats=acting.init_episode_stats(env_state),
        rng=key,
        env_steps=jnp.zeros((), jnp.int32),
        iteration=jnp.zeros((), jnp.int32),
    )


@struct.dataclass
class Rollout:
    """One unroll, every leaf ``[T, B, ...]``: what the update and GAE need (no next observations)."""

    obs: Observation
    raw_action: jax.Array  # pre-tanh sample
    log_prob: jax.Array  # behaviour log-prob of raw_action
    reward: jax.Array  # scaled by config.reward_scaling
    value: jax.Array  # V(obs_t)
    next_value: jax.Array  # V(true next obs): V(final_obs) where done
    termination: jax.Array
    done: jax.Array


def rollout(
    ts: TrainState, key: jax.Array, env: Env, networks: brax_ppo_networks.PPONetworks, config: PPOConfig
) -> tuple[TrainState, Rollout]:
    """Unroll ``config.unroll_length`` steps of all envs with the stochastic policy (parameters unchanged).

    Values of the true next observations are computed on the fly, so next observations (images) are never
    stored. Updates ``ts.env_state`` and the episode statistics ``ts.stats``.
    """
    dist = networks.parametric_action_distribution
    value_fn = functools.partial(networks.value_network.apply, ts.normalizer, ts.params.value)

    def one_step(
        carry: tuple[State, acting.EpisodeStats], k: jax.Array
    ) -> tuple[tuple[State, acting.EpisodeStats], Rollout]:
        state, stats = carry
        logits = networks.policy_network.apply(ts.normalizer, ts.params.policy, state.obs)
        raw = dist.sample_no_postprocessing(logits, k)
        nstate = acting.batched_step(env, state, dist.postprocess(raw))
        out = Rollout(
            obs=state.obs,
            raw_action=raw,
            log_prob=dist.log_prob(logits, raw),
            reward=nstate.reward * config.reward_scaling,
            value=value_fn(state.obs),
            next_value=value_fn(acting.true_next_obs(nstate)),
            termination=termination_of(nstate),
            done=nstate.done.astype(jnp.float32),
        )
        return (nstate, acting.update_episode_stats(stats, nstate)), out

    stats = acting.reset_episode_aggregates(ts.stats)
    (env_state, stats), data = jax.lax.scan(
        one_step, (ts.env_state, stats), jax.random.split(key, config.unroll_length)
    )
    return ts.replace(env_state=env_state, stats=stats), data


def train_iteration(
    ts: TrainState,
    env: Env,
    networks: brax_ppo_networks.PPONetworks,
    config: PPOConfig,
    optimizer: optax.GradientTransformation,
) -> tuple[TrainState, Metrics]:
    """Collect one unroll and run the PPO epochs on it (jit with everything but ``ts`` bound)."""
    key, k_roll, k_upd = jax.random.split(ts.rng, 3)
    ts, data = rollout(ts, k_roll, env, networks, config)
    advantages, returns = compute_gae(
        data.reward,
        data.value,
        data.next_value,
        data.termination,
        data.done,
        config.discounting,
        config.gae_lambda,
    )
    normalizer = ts.normalizer
    if config.normalize_observations:
        s = state_part(data.obs)
        if s is not None:
            normalizer = running_statistics.update(normalizer, s)
    flat = jax.tree.map(
        lambda x: x.reshape((config.batch_size, *x.shape[2:])),
        Batch(data.obs, data.raw_action, data.log_prob, advantages, returns),
    )
    grad_fn = jax.value_and_grad(compute_loss, has_aux=True)

    def minibatch_step(
        carry: tuple[PPOParams, optax.OptState], x: tuple[Batch, jax.Array]
    ) -> tuple[tuple[PPOParams, optax.OptState], Metrics]:
        params, opt_state = carry
        mb, k = x
        (_, metrics), grads = grad_fn(params, normalizer, mb, k, networks, config)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        metrics["grad_norm"] = optax.tree.norm(grads)
        return (optax.apply_updates(params, updates), opt_state), metrics

    def epoch(
        carry: tuple[PPOParams, optax.OptState], k: jax.Array
    ) -> tuple[tuple[PPOParams, optax.OptState], Metrics]:
        k_perm, k_mb = jax.random.split(k)
        perm = jax.random.permutation(k_perm, config.batch_size)
        mbs = jax.tree.map(
            lambda x: x[perm].reshape((config.num_minibatches, config.minibatch_size, *x.shape[1:])), flat
        )
        return jax.lax.scan(minibatch_step, carry, (mbs, jax.random.split(k_mb, config.num_minibatches)))

    (params, opt_state), losses = jax.lax.scan(
        epoch, (ts.params, ts.opt_state), jax.random.split(k_upd, config.num_epochs)
    )
    metrics = {f"train/{k}": jnp.mean(v) for k, v in losses.items()}
    metrics.update(acting.summarize_episode_stats(ts.stats, "train/"))
    metrics["train/value_mean"] = jnp.mean(data.value)
    metrics["train/reward_per_step"] = jnp.mean(data.reward)
    ts = ts.replace(
        params=params,
        opt_state=opt_state,
        normalizer=normalizer,
        rng=key,
        env_steps=ts.env_steps + config.batch_size,
        iteration=ts.iteration + 1,
    )
    return ts, metrics


def make_train_iteration(
    env: Env,
    networks: brax_ppo_networks.PPONetworks,
    config: PPOConfig,
    optimizer: optax.GradientTransformation,
    donate: bool = False,
    out_shardings: Any = None,
) -> Callable[[TrainState], tuple[TrainState, Metrics]]:
    """``train_iteration`` jitted with the env, networks, config and optimiser bound (traced once).

    ``donate``: reuse the input state's buffers for the output (the caller must not use the input again).
    ``out_shardings``: if given, the jit ``out_shardings`` of ``(state, metrics)`` (data-parallel training).
    """
    fn = functools.partial(train_iteration, env=env, networks=networks, config=config, optimizer=optimizer)
    kw = {} if out_shardings is None else {"out_shardings": out_shardings}
    return jax.jit(fn, donate_argnums=(0,) if donate else (), **kw)


# -------------------------------------------------------------------------------------------------------
# Host loop: logging, evaluation, checkpoints, export


class PPOPolicyParams(NamedTuple):
    """Trained parameters in brax's order (``make_inference_fn`` takes ``(normalizer, policy, value)``)."""

    normalizer: running_statistics.RunningStatisticsState
    policy: Params
    value: Params


def policy_params_of(ts: TrainState) -> PPOPolicyParams:
    """The trained parameters of a training state."""
    return PPOPolicyParams(ts.normalizer, ts.params.policy, ts.params.value)


def fold_normalizer(
    policy_params: Params,
    normalizer: running_statistics.NestedMeanStd,
    network: NetworkConfig,
    example_obs: Any,
) -> Params:
    """Policy params with the state normalisation ``(x - mean) / std`` folded into the first layer it feeds.

    The result, applied to raw observations, equals the original on normalised ones (up to float rounding),
    so ``policy.npz`` and ``NumpyPolicy`` need no normaliser. ``example_obs``: one unbatched observation.
    """
    leaves = shared_networks.obs_leaves(example_obs)
    state_key = "state" if isinstance(example_obs, Mapping) else shared_networks.SINGLE_KEY
    if state_key not in leaves or shared_networks.is_image(leaves[state_key]):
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
            offset += network.cnn_dense if shared_networks.is_image(leaf) else leaf.shape[-1]
    rows = slice(offset, offset + mean.shape[0])
    kernel = layer["kernel"]
    w = kernel[rows]
    layer["bias"] = layer["bias"] - jnp.sum((mean / std)[:, None] * w, axis=0)
    layer["kernel"] = kernel.at[rows].set(w / std[:, None])
    return params


def deterministic_policy_params(config: PPOConfig, params: PPOPolicyParams, example_obs: Any) -> Params:
    """``PolicyNetwork(config.policy_network, 2 * A)`` params acting on raw observations (normaliser folded
    in; unchanged when observation normalisation is off or the obs has no state part), host arrays."""
    policy = params.policy
    if config.normalize_observations:
        policy = fold_normalizer(policy, params.normalizer, config.policy_network, example_obs)
    return jax.device_get(policy)


def export_ppo_policy(
    path: str, config: PPOConfig, params: PPOPolicyParams, action_size: int, example_obs: Any
) -> str:
    """Write the deterministic PPO policy ``tanh(loc)`` (normaliser folded in) to ``policy.npz``."""
    folded = deterministic_policy_params(config, params, example_obs)
    return export.export_policy(
        path, config.policy_network, folded, action_size, example_obs, output_size=2 * action_size
    )


def _make_evaluator(
    env: Env, networks: brax_ppo_networks.PPONetworks, config: PPOConfig
) -> Callable[[PPOPolicyParams, int], dict[str, float]]:
    """``evaluate(params, env_steps) -> eval/* metrics`` of the deterministic policy (shared evaluator).

    The evaluation key depends only on the seed and ``env_steps``, never on the training rng, so evaluating
    does not change training (resume stays exact).
    """

    def policy_apply(params: PPOPolicyParams, obs: Observation) -> jax.Array:
        return deterministic_action(networks, params.normalizer, params.policy, obs)

    run = evaluation.make_evaluator(env, policy_apply, config.eval_episodes, config.eval_max_steps)
    base = jax.random.PRNGKey(config.seed + 1)

    def evaluate(params: PPOPolicyParams, env_steps: int) -> dict[str, float]:
        return algo_logging.to_floats(run(params, jax.random.fold_in(base, env_steps)))

    return evaluate


def _crossed(before: int, after: int, every: int) -> bool:
    """Whether a multiple of ``every`` lies in ``(before, after]``."""
    return every > 0 and after // every > before // every


def train(
    env: Env,
    config: PPOConfig,
    *,
    run_dir: str | None = None,
    progress_fn: ProgressFn | None = None,
    eval_env: Env | None = None,
    resume: bool = False,
) -> tuple[Params, dict[str, float]]:
    """Train PPO on ``env`` for ``config.num_iterations`` iterations (``mjxcath.algos`` learner contract).

    Args:
      env: the training env (unbatched contract; vmapped here over ``config.num_envs``).
      config: hyper-parameters; saved as ``<run_dir>/config.json``.
      run_dir: where ``config.json``, ``checkpoints/`` and ``policy.npz`` go (None: nothing is written).
      progress_fn: called ``(env_steps, metrics)`` after every iteration with ``train/*`` metrics, plus
        ``eval/*`` ones after an evaluation.
      eval_env: env for the deterministic-policy evaluation (default ``env``).
      resume: continue from the newest checkpoint in ``run_dir`` if there is one; the result is identical to
        an uninterrupted run with the same config.
    Returns:
      ``(policy_params, metrics)``: params of ``networks.PolicyNetwork(config.policy_network, 2 * A)`` with
      the observation normaliser folded in (``deterministic_policy_params``), so ``tanh(out[..., :A])`` on raw
      observations is the deterministic action; and the last iteration's (and evaluation's) metrics.
    """
    eval_env = env if eval_env is None else eval_env
    optimizer = make_optimizer(config)
    example_obs = _example_obs(env)
    networks = make_networks(env.observation_shape, env.action_size, config, example_obs)
    ts = init_train_state(env, networks, config, optimizer)
    num_devices = sharding.resolve_num_devices(config.num_devices)
    # data parallel: env axis split across devices, the rest replicated (None: the plain single-device path)
    ts, out_shardings = sharding.data_parallel(
        ts, num_devices, config.num_envs, DATA_PARALLEL_AXES, always=config.mesh_always
    )
    checkpointer = None
    if run_dir is not None:
        checkpoint.save_config(run_dir, config, ALGO)
        checkpointer = checkpoint.Checkpointer(run_dir, max_to_keep=config.checkpoints_to_keep)
        if resume and checkpointer.latest_step() is not None:
            ts = checkpointer.restore(ts)
    # init shares some zero arrays: give every leaf its own buffer, so the state can be donated
    ts = sharding.distinct_buffers(ts, out_shardings)
    step_fn = make_train_iteration(env, networks, config, optimizer, donate=True, out_shardings=out_shardings)
    evaluate = _make_evaluator(eval_env, networks, config) if config.eval_episodes > 0 else None
    metrics: dict[str, float] = {}
    try:
        while int(ts.iteration) < config.num_iterations:
            before = int(ts.env_steps)
            ts, m = step_fn(ts)
            after = int(ts.env_steps)
            metrics = algo_logging.to_floats(m)
            last = int(ts.iteration) >= config.num_iterations
            if evaluate is not None and (_crossed(before, after, config.eval_every) or last):
                metrics.update(evaluate(policy_params_of(ts), after))
            if progress_fn is not None:
                progress_fn(after, metrics)
            if checkpointer is not None and (_crossed(before, after, config.checkpoint_every) or last):
                checkpointer.save(after, ts)
    finally:
        if checkpointer is not None:
            checkpointer.close()
    params = policy_params_of(ts)
    if run_dir is not None:
        export_ppo_policy(os.path.join(run_dir, "policy.npz"), config, params, env.action_size, example_obs)
    return deterministic_policy_params(config, params, example_obs), metrics


def restore_train_state(run_dir: str, target: TrainState, step: int | None = None) -> TrainState:
    """The training state checkpointed at ``step`` (default newest) in ``run_dir``, shaped like ``target``."""
    return checkpoint.restore_checkpoint(run_dir, target, step)


def _example_obs(env: Env) -> Observation:
    """One unbatched observation of ``env`` (numpy), fixing leaf shapes and dtypes."""
    return jax.tree.map(np.asarray, env.reset(jax.random.PRNGKey(0)).obs)


def restore_policy(run_dir: str, env: Env, step: int | None = None) -> tuple[NetworkConfig, Params, int]:
    """``(network_config, policy_params, output_size)`` of checkpoint ``step`` (default newest).

    ``policy_params`` are ``deterministic_policy_params`` (normaliser folded in) of a
    ``networks.PolicyNetwork(network_config, output_size)``; ``output_size = 2 * env.action_size``.
    """
    _, config = checkpoint.load_config(run_dir, PPOConfig)
    assert isinstance(config, PPOConfig)
    example_obs = _example_obs(env)
    networks = make_networks(env.observation_shape, env.action_size, config, example_obs)
    target = init_train_state(env, networks, config, make_optimizer(config))
    ts = restore_train_state(run_dir, target, step)
    params = deterministic_policy_params(config, policy_params_of(ts), example_obs)
    return config.policy_network, params, 2 * env.action_size
