"""Deterministic-policy evaluation: ``num_episodes`` episodes in parallel, one per env, until each ends.

Reported (``eval/`` prefix): ``episode_reward`` (+ ``_std``: the sum of the env's ``reward/eq1`` metric, the
paper's eq. (1), when it has one, else of its reward), ``episode_training_reward`` (the sum of the training
reward, shaping included), ``episode_length`` in steps (+ ``_std``),
``episode_seconds`` = length * env.dt (+ ``_std``), ``success_rate`` (fraction of episodes whose ``success``
metric reached > 0.5 at any step, when the env has one) with ``success_seconds`` (+ ``_std``: length * dt over the
successful episodes only, NaN when none succeeded: the paper's "time"), and for every metric k in ``state.metrics``:
``<k>`` (mean over episodes of the per-episode mean), ``<k>_std``, ``<k>_max`` (mean over episodes of the
per-episode maximum) and ``<k>_max_std``; e.g. ``eval/wall_force`` and ``eval/max_contact_force_max``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxcath.algos.acting import averaged_metrics, batched_reset, batched_step
from mjxcath.envs.base import Env

PyTree = Any
#: ``policy_apply(params, obs (E, ...)) -> actions (E, A)`` in [-1, 1], deterministic.
PolicyApply = Callable[[PyTree, PyTree], jax.Array]


def make_evaluator(
    env: Env,
    policy_apply: PolicyApply,
    num_episodes: int,
    max_steps: int,
    gamma: float | None = None,
    value_fn: Callable[[PyTree], jax.Array] | None = None,
) -> Callable[..., dict[str, jax.Array]]:
    """A jitted ``evaluate(params, rng, value_params=None) -> metrics`` running ``num_episodes`` parallel
    episodes for at most ``max_steps`` steps each (an episode still running then counts with its length so far).

    With ``gamma``: also ``eval/discounted_return``, the mean discounted return (the training reward) from the
    reset states; with ``value_fn(value_params, obs (E, ...)) -> (E,)`` too (the learner's value of its policy
    at those states): ``eval/value_reset`` (its mean) and ``eval/critic_calibration`` = ``(mean value - mean return) / |mean
    return|`` (the critic-calibration check).
    """

    def evaluate(params: PyTree, rng: jax.Array, value_params: PyTree = None) -> dict[str, jax.Array]:
        state = batched_reset(env, rng, num_episodes)
        obs0 = state.obs
        e = num_episodes
        keys = averaged_metrics(state.metrics)
        z = jnp.zeros((e,), jnp.float32)
        acc0 = {
            "active": jnp.ones((e,), jnp.float32),
            "reward": z,
            "train_reward": z,
            "discounted": z,
            "length": z,
            "sum": {k: z for k in keys},
            "max": {k: jnp.full((e,), -jnp.inf) for k in keys},
        }

        def cond(carry: tuple[Any, Any, jax.Array]) -> jax.Array:
            _, acc, t = carry
            return jnp.logical_and(t < max_steps, acc["active"].sum() > 0)

        def body(carry: tuple[Any, Any, jax.Array]) -> tuple[Any, Any, jax.Array]:
            s, acc, t = carry
            nxt = batched_step(env, s, policy_apply(params, s.obs))
            a = acc["active"]
            acc = {
                "active": a * (1.0 - nxt.done),
                "reward": acc["reward"] + a * nxt.metrics.get("reward/eq1", nxt.reward),
                "train_reward": acc["train_reward"] + a * nxt.reward,
                "discounted": acc["discounted"] + a * nxt.reward * (1.0 if gamma is None else gamma) ** t,
                "length": acc["length"] + a,
                "sum": {k: acc["sum"][k] + a * nxt.metrics[k] for k in keys},
                "max": {
                    k: jnp.where(a > 0, jnp.maximum(acc["max"][k], nxt.metrics[k]), acc["max"][k])
                    for k in keys
                },
            }
            return nxt, acc, t + 1

        _, acc, _ = jax.lax.while_loop(cond, body, (state, acc0, jnp.int32(0)))
        length = jnp.maximum(acc["length"], 1.0)
        out = {
            "eval/episode_reward": acc["reward"].mean(),
            "eval/episode_reward_std": acc["reward"].std(),
            "eval/episode_training_reward": acc["train_reward"].mean(),
            "eval/episode_length": acc["length"].mean(),
            "eval/episode_length_std": acc["length"].std(),
            "eval/episode_seconds": acc["length"].mean() * env.dt,
            "eval/episode_seconds_std": acc["length"].std() * env.dt,
        }
        for k in keys:
            mean_k = acc["sum"][k] / length
            out[f"eval/{k}"] = mean_k.mean()
            out[f"eval/{k}_std"] = mean_k.std()
            out[f"eval/{k}_max"] = acc["max"][k].mean()
            out[f"eval/{k}_max_std"] = acc["max"][k].std()
        if gamma is not None:
            ret = acc["discounted"]
            out["eval/discounted_return"] = ret.mean()
            if value_fn is not None:
                v = value_fn(value_params, obs0)
                out["eval/value_reset"] = v.mean()
                out["eval/critic_calibration"] = (v.mean() - ret.mean()) / jnp.maximum(
                    jnp.abs(ret.mean()), 1e-6
                )
        if "success" in acc["max"]:
            succ = (acc["max"]["success"] > 0.5).astype(jnp.float32)
            out["eval/success_rate"] = succ.mean()
            # the paper's "time": seconds to the target over the successful episodes (NaN when none succeeded)
            n = succ.sum()
            t = acc["length"] * env.dt
            mean_t = jnp.where(n > 0, (succ * t).sum() / jnp.maximum(n, 1.0), jnp.nan)
            var_t = (succ * (t - mean_t) ** 2).sum() / jnp.maximum(n, 1.0)
            out["eval/success_seconds"] = mean_t
            out["eval/success_seconds_std"] = jnp.where(n > 0, jnp.sqrt(var_t), jnp.nan)
        return out

    return jax.jit(evaluate)


def make_value_profile(
    env: Env,
    policy_apply: PolicyApply,
    value_fn: Callable[[PyTree, PyTree], jax.Array],
    num_episodes: int,
    max_steps: int,
    gamma: float,
) -> Callable[..., dict[str, jax.Array]]:
    """A jitted ``profile(params, rng, value_params) -> {"value", "return_to_go", "alive"}``, each
    ``(max_steps, num_episodes)``: the critic-calibration check along whole episodes rather than at the reset
    states only. ``num_episodes`` deterministic episodes from ``batched_reset(env, rng, num_episodes)`` (the
    evaluator's resets for the same key); at step t of episode e, ``value`` is ``value_fn(value_params, obs_t)``
    (the learner's estimate of its policy's discounted return from there), ``return_to_go`` the Monte-Carlo
    ``sum_{k >= t} gamma^(k-t) r_k`` of the training reward until the episode ends (an episode still running at
    ``max_steps`` is cut there, as in ``make_evaluator``), and ``alive`` 1 while the episode runs (its first
    episode only: steps after the first ``done`` are 0 and carry nothing)."""

    def profile(params: PyTree, rng: jax.Array, value_params: PyTree) -> dict[str, jax.Array]:
        state = batched_reset(env, rng, num_episodes)

        def body(carry: tuple[Any, jax.Array], _: None) -> tuple[Any, tuple[jax.Array, ...]]:
            s, alive = carry
            value = value_fn(value_params, s.obs)
            nxt = batched_step(env, s, policy_apply(params, s.obs))
            return (nxt, alive * (1.0 - nxt.done)), (value, alive * nxt.reward, alive)

        ones = jnp.ones((num_episodes,), jnp.float32)
        _, (value, reward, alive) = jax.lax.scan(body, (state, ones), None, length=max_steps)

        def back(after: jax.Array, step: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
            r, a = step
            g = a * (r + gamma * after)
            return g, g

        _, to_go = jax.lax.scan(back, jnp.zeros_like(ones), (reward, alive), reverse=True)
        return {"value": value, "return_to_go": to_go, "alive": alive}

    return jax.jit(profile)


def value_profile_table(profile: dict[str, Any], every: int) -> list[dict[str, float]]:
    """Rows of a ``make_value_profile`` result (host arrays): at steps 0, ``every``, 2 ``every``, ... while
    some episode runs, over the episodes running at that step: ``step``, ``episodes``, ``value`` and
    ``return_to_go`` (their means), ``gap`` = ``value - return_to_go`` (in the return's units: readable where the
    return is near 0 and a relative error has no scale), ``calibration`` = ``gap / |return_to_go|`` of the
    means (``eval/critic_calibration``'s form; step 0 is that check) and ``calibration_se``, its standard error
    over the episodes: the standard error of the mean of the per-episode differences ``value - return_to_go``
    over ``|return_to_go|`` (NaN with one episode). With a few dozen episodes whose returns spread widely (random
    resets) it is of the order of the 15 % calibration target."""
    if every < 1:
        raise ValueError(f"every must be >= 1 step, got {every}")
    value, to_go, alive = (np.asarray(profile[k], np.float64) for k in ("value", "return_to_go", "alive"))
    rows = []
    for t in range(0, value.shape[0], every):
        on = alive[t] > 0
        if not on.any():
            break
        v, g = float(value[t][on].mean()), float(to_go[t][on].mean())
        diff, n = value[t][on] - to_go[t][on], int(on.sum())
        se = float(diff.std(ddof=1) / np.sqrt(n)) if n > 1 else math.nan
        rows.append(
            {
                "step": float(t),
                "episodes": float(n),
                "value": v,
                "return_to_go": g,
                "gap": v - g,
                "calibration": (v - g) / max(abs(g), 1e-6),
                "calibration_se": se / max(abs(g), 1e-6),
            }
        )
    return rows
