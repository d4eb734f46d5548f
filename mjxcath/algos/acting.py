"""Vectorised acting helpers: batched reset/step, observation codecs for replay, transitions, unrolls,
and on-device episode-statistics accumulation.

Everything here is pure and jittable; arrays carry a leading ``E`` (number of parallel envs) axis.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from mjxcath.envs.base import Env, State

PyTree = Any


def example_obs(env: Env) -> PyTree:
    """One unbatched observation's shapes and dtypes (``jax.ShapeDtypeStruct`` leaves): what network init,
    normaliser folding and ``policy.npz`` export need; traced, never run or compiled."""
    return jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs


def batched_reset(env: Env, rng: jax.Array, num_envs: int) -> State:
    """``num_envs`` envs reset from split keys of ``rng``; every State leaf gets a leading ``(E,)`` axis."""
    return jax.vmap(env.reset)(jax.random.split(rng, num_envs))


def batched_step(env: Env, state: State, action: jax.Array) -> State:
    """``vmap(env.step)``. ``state (E, ...), action (E, A) -> State (E, ...)``."""
    return jax.vmap(env.step)(state, action)


def applied_action(env: Env, action: jax.Array) -> jax.Array:
    """The actions ``env`` applies for a batch ``action (E, A)``: what replay should store as taken (a
    navigation env zeroes non-finite entries and clips to [-1, 1]; ``Env.applied_action``)."""
    fn = getattr(env, "applied_action", None)
    return action if fn is None else jax.vmap(fn)(action)


def true_next_obs(state: State) -> PyTree:
    """The observation a transition led to: ``info["final_obs"]`` where done, else ``obs``."""
    final = state.info.get("final_obs", state.obs)
    return jax.tree.map(lambda f, o: _where_batch(state.done > 0, f, o), final, state.obs)


def _where_batch(mask: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """``where(mask, a, b)`` with ``mask (E,)`` broadcast over trailing axes of ``a, b (E, ...)``."""
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - mask.ndim)), a, b)


@dataclasses.dataclass(frozen=True)
class ObsCodec:
    """How observations are stored in replay: as is, or (``compact``) with pixels replaced by the env's
    ``render_state`` and re-rendered with ``render_fn`` (``env.render_from_state``) at sample time.

    Attributes:
      compact: store render states instead of pixels.
      render_fn: unbatched ``render_state -> uint8 (H, W, C)``; required when compact.
      pixels_key: for dict observations, the key holding the pixels (ignored for array observations).
    """

    compact: bool = False
    render_fn: Callable[[jax.Array], jax.Array] | None = None
    pixels_key: str = "pixels"

    def _replace_pixels(self, obs: PyTree, render_state: jax.Array) -> PyTree:
        if isinstance(obs, dict):
            return {**obs, self.pixels_key: render_state}
        return render_state

    def encode(self, state: State) -> PyTree:
        """Stored form of ``state.obs`` (batched State)."""
        if not self.compact:
            return state.obs
        return self._replace_pixels(state.obs, state.info["render_state"])

    def encode_next(self, state: State) -> PyTree:
        """Stored form of the true next observation (``final_obs`` / ``final_render_state`` where done)."""
        nxt = true_next_obs(state)
        if not self.compact:
            return nxt
        rs = _where_batch(state.done > 0, state.info["final_render_state"], state.info["render_state"])
        return self._replace_pixels(nxt, rs)

    def decode(self, stored: PyTree, batch_ndim: int = 1) -> PyTree:
        """Network-ready observations from stored ones with ``batch_ndim`` leading batch axes."""
        if not self.compact:
            return stored
        assert self.render_fn is not None, "compact replay needs render_fn"
        rs = stored[self.pixels_key] if isinstance(stored, dict) else stored
        lead = rs.shape[:batch_ndim]
        flat = rs.reshape((-1, *rs.shape[batch_ndim:]))
        img = jax.vmap(self.render_fn)(flat)
        img = img.reshape((*lead, *img.shape[1:]))
        return self._replace_pixels(stored, img) if isinstance(stored, dict) else img


def make_obs_codec(env: Env, compact_pixels: bool, pixels_key: str = "pixels") -> ObsCodec:
    """A codec storing render states when ``compact_pixels`` and the env renders pixels from a render state.

    An env qualifies when it has ``render_from_state`` and its observation has pixels (a pixel-shaped array, or a
    dict with ``pixels_key``); a navigation env with state observations stores its observations as they are.
    """
    render = getattr(env, "render_from_state", None)
    shape = env.observation_shape
    has_pixels = (isinstance(shape, dict) and pixels_key in shape) or (
        isinstance(shape, tuple) and len(shape) == 3
    )
    if compact_pixels and render is not None and has_pixels:
        return ObsCodec(True, render, pixels_key)
    return ObsCodec(False, None, pixels_key)


@struct.dataclass
class Transition:
    """A batch of transitions; leaves have leading batch axes, e.g. ``(T, E)`` from an unroll.

    Attributes:
      obs: stored observation before the step.
      action: ``(..., A)`` action taken.
      reward: ``(...)`` reward.
      done: ``(...)`` 1.0 when the episode ended (termination or truncation).
      terminated: ``(...)`` 1.0 when it ended by termination (no bootstrapping): ``done * (1 - truncation)``.
      next_obs: stored true next observation (before any auto-reset).
      extras: algorithm-specific per-step data (e.g. log-probs for PPO); ``{}`` if none.
    """

    obs: PyTree
    action: jax.Array
    reward: jax.Array
    done: jax.Array
    terminated: jax.Array
    next_obs: PyTree
    extras: dict[str, jax.Array]


def make_transition(
    codec: ObsCodec, prev: State, action: jax.Array, nxt: State, extras: dict[str, jax.Array] | None = None
) -> Transition:
    """The transition ``prev --action--> nxt`` of a batched env (stored forms of obs from ``codec``)."""
    trunc = nxt.info.get("truncation", jnp.zeros_like(nxt.done))
    return Transition(
        obs=codec.encode(prev),
        action=action,
        reward=nxt.reward,
        done=nxt.done,
        terminated=nxt.done * (1.0 - trunc),
        next_obs=codec.encode_next(nxt),
        extras=extras or {},
    )


@struct.dataclass
class EpisodeStats:
    """Running per-env episode sums and aggregates over completed episodes (since the last ``reset``).

    Per env ``(E,)``: ``reward``, ``length``, ``metric_sum[k]``, ``metric_max[k]`` of the current episode.
    Scalars: ``count`` completed episodes, ``sum_reward``, ``sum_length``, ``sum_metric_mean[k]`` (sum over
    completed episodes of the per-episode mean of metric k), ``sum_metric_max[k]`` (same for the maximum);
    per-step sums over every env step (finished episode or not): ``steps``, ``step_reward``,
    ``step_metric[k]`` (training curves while episodes are still running: with 1024 envs, 600k steps are
    fewer than one 2000-step episode per env).
    """

    reward: jax.Array
    length: jax.Array
    metric_sum: dict[str, jax.Array]
    metric_max: dict[str, jax.Array]
    count: jax.Array
    sum_reward: jax.Array
    sum_length: jax.Array
    sum_metric_mean: dict[str, jax.Array]
    sum_metric_max: dict[str, jax.Array]
    steps: jax.Array
    step_reward: jax.Array
    step_metric: dict[str, jax.Array]


LABEL_METRICS = ("arch",)
"""Metrics that label an episode rather than measure it (a phantom pool's arch index): no mean or maximum of them
is logged."""


def averaged_metrics(metrics: dict) -> list[str]:
    """The keys of ``metrics`` that the logs average, sorted (all but ``LABEL_METRICS``)."""
    return sorted(k for k in metrics if k not in LABEL_METRICS)


def init_episode_stats(state: State) -> EpisodeStats:
    """Empty statistics for the batched ``state`` (metric keys from ``state.metrics``, labels left out)."""
    e = state.done.shape[0]
    z = jnp.zeros((e,), jnp.float32)
    keys = averaged_metrics(state.metrics)
    return EpisodeStats(
        reward=z,
        length=z,
        metric_sum={k: z for k in keys},
        metric_max={k: jnp.full((e,), -jnp.inf, jnp.float32) for k in keys},
        count=jnp.zeros((), jnp.float32),
        sum_reward=jnp.zeros((), jnp.float32),
        sum_length=jnp.zeros((), jnp.float32),
        sum_metric_mean={k: jnp.zeros((), jnp.float32) for k in keys},
        sum_metric_max={k: jnp.zeros((), jnp.float32) for k in keys},
        steps=jnp.zeros((), jnp.float32),
        step_reward=jnp.zeros((), jnp.float32),
        step_metric={k: jnp.zeros((), jnp.float32) for k in keys},
    )


def update_episode_stats(stats: EpisodeStats, state: State) -> EpisodeStats:
    """Add one batched step (``state`` after ``step``) and fold finished episodes into the aggregates."""
    done = state.done.astype(jnp.float32)
    reward = stats.reward + state.reward
    length = stats.length + 1.0
    msum = {k: stats.metric_sum[k] + state.metrics[k] for k in stats.metric_sum}
    mmax = {k: jnp.maximum(stats.metric_max[k], state.metrics[k]) for k in stats.metric_max}
    keep = 1.0 - done
    return EpisodeStats(
        reward=reward * keep,
        length=length * keep,
        metric_sum={k: v * keep for k, v in msum.items()},
        metric_max={k: jnp.where(done > 0, -jnp.inf, v) for k, v in mmax.items()},
        count=stats.count + done.sum(),
        sum_reward=stats.sum_reward + (reward * done).sum(),
        sum_length=stats.sum_length + (length * done).sum(),
        sum_metric_mean={k: stats.sum_metric_mean[k] + (msum[k] / length * done).sum() for k in msum},
        sum_metric_max={k: stats.sum_metric_max[k] + jnp.where(done > 0, mmax[k], 0.0).sum() for k in mmax},
        steps=stats.steps + jnp.float32(done.shape[0]),
        step_reward=stats.step_reward + state.reward.sum(),
        step_metric={k: stats.step_metric[k] + state.metrics[k].sum() for k in stats.step_metric},
    )


def summarize_episode_stats(stats: EpisodeStats, prefix: str = "train/") -> dict[str, jax.Array]:
    """Means over completed episodes: ``episode_reward``, ``episode_length``, ``episodes``, ``<k>``
    (mean of per-episode means), ``<k>_max`` (mean of per-episode maxima); NaN when none completed. Means
    over every env step since the last reset: ``step_reward`` and ``step/<k>`` (NaN when no step ran)."""
    n = stats.count
    safe = jnp.maximum(n, 1.0)
    nan_if_none = lambda x: jnp.where(n > 0, x / safe, jnp.nan)
    out = {
        f"{prefix}episodes": n,
        f"{prefix}episode_reward": nan_if_none(stats.sum_reward),
        f"{prefix}episode_length": nan_if_none(stats.sum_length),
    }
    for k in stats.sum_metric_mean:
        out[f"{prefix}{k}"] = nan_if_none(stats.sum_metric_mean[k])
        out[f"{prefix}{k}_max"] = nan_if_none(stats.sum_metric_max[k])
    per_step = lambda x: jnp.where(stats.steps > 0, x / jnp.maximum(stats.steps, 1.0), jnp.nan)
    out[f"{prefix}step_reward"] = per_step(stats.step_reward)
    for k in stats.step_metric:
        out[f"{prefix}step/{k}"] = per_step(stats.step_metric[k])
    return out


def reset_episode_aggregates(stats: EpisodeStats) -> EpisodeStats:
    """Zero the completed-episode and per-step aggregates (keep the running per-env sums)."""
    zero = jnp.zeros((), jnp.float32)
    return stats.replace(
        count=zero,
        sum_reward=zero,
        sum_length=zero,
        sum_metric_mean={k: zero for k in stats.sum_metric_mean},
        sum_metric_max={k: zero for k in stats.sum_metric_max},
        steps=zero,
        step_reward=zero,
        step_metric={k: zero for k in stats.step_metric},
    )


PolicyFn = Callable[[PyTree, PyTree, jax.Array], tuple[jax.Array, PyTree, dict[str, jax.Array]]]


def unroll(
    env: Env,
    codec: ObsCodec,
    policy: PolicyFn,
    env_state: State,
    policy_state: PyTree,
    stats: EpisodeStats,
    rng: jax.Array,
    length: int,
) -> tuple[State, PyTree, EpisodeStats, Transition]:
    """``length`` batched steps of ``policy(policy_state, obs (E, ...), rng) -> (action (E, A), policy_state,
    extras)``. Returns the final env state, policy state, updated stats and time-major transitions ``(T, E)``.
    The policy sees observations only: a policy with per-episode state (e.g. OU noise) keeps what it needs
    in ``policy_state``."""

    def body(carry: tuple[State, PyTree, EpisodeStats], key: jax.Array) -> tuple[Any, Transition]:
        s, ps, st = carry
        action, ps, extras = policy(ps, s.obs, key)
        nxt = batched_step(env, s, action)
        return (nxt, ps, update_episode_stats(st, nxt)), make_transition(codec, s, action, nxt, extras)

    (env_state, policy_state, stats), traj = jax.lax.scan(
        body, (env_state, policy_state, stats), jax.random.split(rng, length)
    )
    return env_state, policy_state, stats, traj
