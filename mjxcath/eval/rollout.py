"""Seeded evaluation episodes in one batch, recorded step by step on the host.

``rollout(env, policy_apply, params, config)`` runs ``num_episodes`` seeded episodes in parallel (a jitted
``lax.scan`` chunk of ``chunk`` steps, looped on the host until every episode has ended or ``max_steps`` steps
ran) and returns a host-side ``Trajectory`` (every per-step metric, the head position, optionally the pixel
observations and qpos/mocap_pos for 3-D rendering).

Episode boundaries: step ``t`` belongs to an episode iff no ``done`` occurred before it (the terminal step
counts). The env auto-resets on ``done``, so the data after a terminal step is the reset state: the head
position, qpos and frame of the terminal step itself are not in the batched data, only in ``info``: the pixel
observation (``info["final_obs"]``) and the head position (``info["final_head"]``). With ``final_head`` (the
navigation env) the path length sums the head's displacement over all of the episode's steps, the terminal one
included; for an env without it, over the steps *before* the terminal step (``Trajectory.head_final`` False).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxcath.algos.acting import batched_step
from mjxcath.envs.base import Env
from mjxcath.eval.policy import PolicyApply

PyTree = Any


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """How the evaluation episodes are run and what is recorded."""

    num_episodes: int = 10
    """Episodes run in parallel (one env each; paper: 10)."""
    max_steps: int = 2000
    """Control steps at most per episode (paper: 2000); episodes still running then count as unfinished."""
    seed: int = 0
    """PRNG seed of the resets (episode i uses ``split(PRNGKey(seed), num_episodes)[i]``) and of a sampled
    policy's action noise (a separate stream)."""
    chunk: int = 50
    """Steps per jitted ``lax.scan`` call; the host checks for the end of all episodes between chunks."""
    record_frames: bool = False
    """Keep the pixel observations (the agent's view) of every step."""
    record_qpos: bool = False
    """Keep ``qpos`` of every step and ``mocap_pos`` at reset (for 3-D rendering with MuJoCo)."""
    arches_in_turn: bool = True
    """With an env on a phantom pool (``env.pool``): episode i runs on the pool's phantom ``i mod len(pool)``, so
    every phantom gets ``num_episodes / len(pool)`` episodes (within one); False: each reset draws its phantom at
    random, as in training."""
    repeats: int = 1
    """Copies of the ``num_episodes`` reset states in the batch (``repeats * num_episodes`` envs): copy k holds
    policy k's episodes when several policies are evaluated at once (``combine_policies``), every policy
    starting from the same states. (Under MuJoCo Warp the contact capacity ``naconmax`` is one pool for the whole
    batch, so near capacity a batch can overflow where separate evaluations would not: ``overflow_steps``.)"""

    def __post_init__(self) -> None:
        if min(self.num_episodes, self.max_steps, self.chunk, self.repeats) < 1:
            raise ValueError("RolloutConfig needs num_episodes, max_steps, chunk and repeats >= 1")

    @property
    def batch(self) -> int:
        """Envs in the batch: ``repeats * num_episodes``."""
        return self.repeats * self.num_episodes


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Host-side record of a batched rollout (E episodes, T recorded steps; step t is the t-th env.step).

    ``reward``/``done`` (E, T); ``metrics[k]`` (E, T) (the env's per-step metrics, computed before the
    auto-reset); ``head`` (E, T, 3) head position after step t (pre-reset where ``done`` if ``head_final``,
    else the reset state there);
    ``head0`` (E, 3) at reset; ``frames`` (E, T + 1, H, W, C) uint8 pixel obs (index 0: reset, t + 1: after
    step t, pre-reset) or None; ``qpos`` (E, T + 1, nq) (index 0: reset; the reset state after a terminal
    step) or None; ``mocap_pos`` (E, nmocap, 3) at reset or None; ``actions`` (E, T, A) the policy's action of
    step t clipped to [-1, 1] as the env applies it, or None; ``wall_s`` wall time of the loop (s).
    """

    reward: np.ndarray
    done: np.ndarray
    metrics: dict[str, np.ndarray]
    head: np.ndarray
    head0: np.ndarray
    frames: np.ndarray | None = None
    qpos: np.ndarray | None = None
    mocap_pos: np.ndarray | None = None
    actions: np.ndarray | None = None
    wall_s: float = 0.0
    head_final: bool = False


def combine_policies(
    policies: list[tuple[PolicyApply, PyTree]], num_episodes: int
) -> tuple[PolicyApply, PyTree]:
    """One ``(policy_apply, params)`` for a batch of ``len(policies) * num_episodes`` envs: policy k acts in envs
    ``[k * num_episodes, (k + 1) * num_episodes)`` (any mix of architectures; each is applied to its slice)."""
    applies = [a for a, _ in policies]

    def apply_all(params: list[PyTree], obs: PyTree, key: jax.Array) -> jax.Array:
        # one key for every slice: sampled policies draw the same noise (common random numbers across copies)
        outs = []
        for k, (apply_k, p) in enumerate(zip(applies, params, strict=True)):
            sl = jax.tree.map(lambda x, k=k: x[k * num_episodes : (k + 1) * num_episodes], obs)
            outs.append(apply_k(p, sl, key))
        return jnp.concatenate(outs, axis=0)

    return apply_all, [p for _, p in policies]


def select_episodes(traj: Trajectory, start: int, stop: int) -> Trajectory:
    """The episodes ``[start, stop)`` of a batched trajectory (e.g. one policy's copy, see ``repeats``)."""
    sl = slice(start, stop)
    pick = lambda x: None if x is None else x[sl]  # noqa: E731
    return dataclasses.replace(
        traj,
        reward=traj.reward[sl],
        done=traj.done[sl],
        metrics={k: v[sl] for k, v in traj.metrics.items()},
        head=traj.head[sl],
        head0=traj.head0[sl],
        frames=pick(traj.frames),
        qpos=pick(traj.qpos),
        mocap_pos=pick(traj.mocap_pos),
        actions=pick(traj.actions),
    )


def _pixels(obs: PyTree) -> jax.Array | None:
    """The pixel leaf of an observation (array with uint8 dtype, or the ``pixels`` key of a dict)."""
    if isinstance(obs, dict):
        obs = obs.get("pixels")
    if obs is None or obs.dtype != jnp.uint8:
        return None
    return obs


def rollout(
    env: Env,
    policy_apply: PolicyApply,
    params: PyTree,
    config: RolloutConfig = RolloutConfig(),
    progress: Callable[[int, int, float], None] | None = None,
) -> Trajectory:
    """Run ``config.num_episodes`` seeded episodes (times ``config.repeats``) in one batch and record them.

    Args:
      env: an mjxcath env (``reset``/``step`` contract; ``info["head"]`` and ``scene`` for the
        head: envs without a scene record zeros).
      policy_apply: ``(params, obs (E, ...), key) -> actions (E, A)``; ``key`` is split off a stream seeded by
        ``fold_in(PRNGKey(config.seed), 1)`` each step (the resets use ``PRNGKey(config.seed)``).
      params: the policy's params.
      config: episodes, step limit, seed, what to record.
      progress: optional ``progress(steps_done, episodes_running, elapsed_s)`` called after every chunk.
    Returns:
      the ``Trajectory`` of ``config.batch`` episodes (T = steps run, a multiple of ``chunk`` cut to
      ``max_steps``; the loop runs until every episode of the batch has ended).
    """
    e = config.batch
    scene = getattr(env, "scene", None)
    head_site = None if scene is None else int(scene.head_site)

    def head_of(state: Any) -> jax.Array:
        if head_site is None:
            return jnp.zeros((e, 3), jnp.float32)
        if "final_head" in state.info:  # the pre-reset head of a terminal step
            return state.info["final_head"].astype(jnp.float32)
        return state.info["head"].astype(jnp.float32)

    def body(carry: tuple[Any, jax.Array], _: None) -> tuple[tuple[Any, jax.Array], dict[str, Any]]:
        state, key = carry
        key, k_act = jax.random.split(key)
        action = policy_apply(params, state.obs, k_act)
        nxt = batched_step(env, state, action)
        out: dict[str, Any] = {
            # as the env applies it (clipped to [-1, 1]; a non-finite entry shows as NaN here, 0 in the env)
            "action": jnp.clip(action, -1.0, 1.0).astype(jnp.float32),
            "reward": nxt.reward,
            "done": nxt.done,
            "metrics": nxt.metrics,
            "head": head_of(nxt),
        }
        if config.record_frames:
            px = _pixels(nxt.info.get("final_obs", nxt.obs))
            if px is not None:
                out["frames"] = px
        if config.record_qpos:
            out["qpos"] = nxt.data.qpos
        return (nxt, key), out

    def reset_fn(key: jax.Array) -> Any:
        # the same keys for every copy, reset in one vmap: concatenating reset states instead would break
        # MuJoCo Warp, whose contact arrays have a leading dim summed over the batch (naconmax), not per env
        keys = jnp.concatenate([jax.random.split(key, config.num_episodes)] * config.repeats, axis=0)
        pool = getattr(env, "pool", None)
        if pool is None or not config.arches_in_turn:
            return jax.vmap(env.reset)(keys)
        arches = jnp.arange(config.num_episodes, dtype=jnp.int32) % len(pool)
        return jax.vmap(env.reset)(keys, jnp.concatenate([arches] * config.repeats, axis=0))

    reset = jax.jit(reset_fn)
    chunk = jax.jit(lambda s: jax.lax.scan(body, s, None, length=config.chunk))
    t0 = time.time()
    init = reset(jax.random.PRNGKey(config.seed))  # ``chunk`` does not donate: ``init`` stays valid
    # the action keys (sampled policies): a stream of their own, apart from the resets' keys
    carry = (init, jax.random.fold_in(jax.random.PRNGKey(config.seed), 1))
    pieces: list[dict[str, Any]] = []
    ended = np.zeros((e,), bool)
    steps = 0
    while steps < config.max_steps and not ended.all():
        carry, out = chunk(carry)
        out = jax.device_get(out)
        pieces.append(out)
        ended |= np.asarray(out["done"]).max(axis=0) > 0
        steps += config.chunk
        if progress is not None:
            progress(min(steps, config.max_steps), int((~ended).sum()), time.time() - t0)
    wall = time.time() - t0

    def cat(get: Callable[[dict[str, Any]], np.ndarray]) -> np.ndarray:
        # scan output is time-major (T, E, ...): -> (E, T, ...), cut to max_steps
        return np.swapaxes(np.concatenate([get(p) for p in pieces], axis=0), 0, 1)[:, : config.max_steps]

    frames = qpos = mocap = None  # the reset state's pieces are fetched alone, not its whole MJX data
    if config.record_frames and "frames" in pieces[0]:
        frames = np.concatenate([np.asarray(_pixels(init.obs))[:, None], cat(lambda p: p["frames"])], axis=1)
    if config.record_qpos:
        qpos = np.concatenate([np.asarray(init.data.qpos)[:, None], cat(lambda p: p["qpos"])], axis=1)
        mocap = np.asarray(init.data.mocap_pos)
    head0 = np.zeros((e, 3), np.float32) if head_site is None else np.asarray(init.info["head"])
    return Trajectory(
        reward=cat(lambda p: p["reward"]).astype(np.float64),
        done=cat(lambda p: p["done"]).astype(np.float64),
        metrics={k: cat(lambda p, k=k: p["metrics"][k]).astype(np.float64) for k in pieces[0]["metrics"]},
        head=cat(lambda p: p["head"]).astype(np.float64),
        head0=head0.astype(np.float64),
        actions=cat(lambda p: p["action"]).astype(np.float64),
        frames=frames,
        qpos=qpos,
        mocap_pos=mocap,
        wall_s=wall,
        head_final=head_site is not None and "final_head" in init.info,
    )
