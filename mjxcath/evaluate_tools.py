"""Evaluation of a policy with per-step trajectories: paper Table III metrics, filmstrips, 3-D views.

Pipeline:
  1. ``load_policy(npz)`` rebuilds the JAX ``PolicyNetwork`` from an exported ``policy.npz``: its deterministic
     action (the paper's evaluation), or with ``mode="sampled"`` a draw from a PPO policy's tanh-Gaussian, as the
     policy acted while it trained.
  2. ``rollout(env, policy_apply, params, config)`` runs ``num_episodes`` seeded episodes in parallel (one batch;
     a jitted ``lax.scan`` chunk of ``chunk`` steps, looped on the host until every episode has ended or
     ``max_steps`` steps ran) and returns a host-side ``Trajectory`` (every per-step metric, the head position,
     optionally the pixel observations and qpos/mocap_pos for 3-D rendering).
  3. ``episode_metrics(traj, dt)`` -> per-episode numbers (pure numpy, tested on hand-made trajectories);
     ``summarize(ep)`` -> mean/std over episodes; ``markdown_table`` lays them out like the paper's Table III.

Episode boundaries: step ``t`` belongs to an episode iff no ``done`` occurred before it (the terminal step
counts). The env auto-resets on ``done``, so the data after a terminal step is the reset state: the head
position, qpos and frame of the terminal step itself are not in the batched data, only in ``info``: the pixel
observation (``info["final_obs"]``) and the head position (``info["final_head"]``). With ``final_head`` (the
navigation env) the path length sums the head's displacement over all of the episode's steps, the terminal one
included; for an env without it, over the steps *before* the terminal step (``Trajectory.head_final`` False).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxcath.algos.acting import batched_step
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, deterministic_action
from mjxcath.envs.base import Env

PyTree = Any
#: ``policy_apply(params, obs (E, ...), key) -> actions (E, A)`` in [-1, 1]; ``key`` is a fresh PRNG key per
#: step (deterministic policies ignore it).
PolicyApply = Callable[[PyTree, PyTree, jax.Array], jax.Array]
#: ``load_policy`` modes: the deterministic action, or a sample of the policy's action distribution.
POLICY_MODES = ("deterministic", "sampled")


# ----------------------------------------------------------------------------------------------- policy
def unflatten_params(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    """``{"a/b/kernel": x}`` -> ``{"params": {"a": {"b": {"kernel": x}}}}`` (inverse of ``export.flatten_params``)."""
    root: dict[str, Any] = {}
    for path, value in flat.items():
        node = root
        *parents, leaf = path.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = jnp.asarray(value)
    return {"params": root}


def _checked_meta(f: Any, path: str) -> dict[str, Any]:
    """The ``meta`` record of an open ``policy.npz``, its format checked."""
    from mjxcath.algos.export import FORMAT

    meta: dict[str, Any] = json.loads(str(f["meta"]))
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: not an {FORMAT} file (format {meta.get('format')!r})")
    return meta


def read_meta(path: str) -> dict[str, Any]:
    """The ``meta`` record of a ``policy.npz`` (format, network, action/output sizes, obs spec)."""
    with np.load(path, allow_pickle=False) as f:
        return _checked_meta(f, path)


def has_distribution(meta: dict[str, Any]) -> bool:
    """Whether a ``policy.npz`` holds an action distribution: output ``[loc, std_raw]`` (``output_size == 2 A``,
    PPO's export), not a deterministic actor alone (``output_size == A``, DDPG's)."""
    return int(meta["output_size"]) == 2 * int(meta["action_size"])


def obs_type_of(meta: dict[str, Any]) -> str:
    """The ``navigate`` env's ``obs_type`` a ``policy.npz`` was exported for: ``"both"`` (dict of image and state),
    ``"pixels"`` (one HWC image) or ``"state"`` (one vector)."""
    if meta.get("dict_obs"):
        return "both"
    return "pixels" if len(next(iter(meta["obs_spec"].values()))["shape"]) == 3 else "state"


def tanh_normal_std(policy_out: Any, action_size: int) -> Any:
    """The std ``softplus(std_raw) + 1e-3`` of PPO's pre-tanh Gaussian, from ``policy_out = [loc, std_raw]``:
    brax's ``NormalTanhDistribution(action_size).create_dist``, as ``sample_tanh_normal`` draws. ``(..., 2A) ->
    (..., A)``."""
    from brax.training.distribution import NormalTanhDistribution

    return NormalTanhDistribution(event_size=action_size).create_dist(policy_out).scale


def sample_tanh_normal(policy_out: jax.Array, action_size: int, key: jax.Array) -> jax.Array:
    """``tanh(loc + std * N(0, 1))`` with ``std = softplus(std_raw) + 1e-3``, ``policy_out = [loc, std_raw]``:
    brax's ``NormalTanhDistribution(action_size).sample``, the distribution PPO trains with
    (``mjxcath.algos.ppo``). ``(E, 2A) -> (E, A)``."""
    from brax.training.distribution import NormalTanhDistribution

    return NormalTanhDistribution(event_size=action_size).sample(policy_out, key)


def load_policy(path: str, mode: str = "deterministic") -> tuple[PolicyApply, PyTree, dict[str, Any]]:
    """Rebuild the JAX policy of a ``policy.npz`` (``mjxcath-policy-v1``).

    Args:
      path: the exported policy.
      mode: ``"deterministic"``: ``tanh(PolicyNetwork(obs)[..., :A])``, the function ``NumpyPolicy`` computes;
        ``"sampled"``: ``sample_tanh_normal`` of the output (a PPO policy only: ``has_distribution``).
    Returns:
      ``(policy_apply, params, meta)`` with ``policy_apply(params, obs (E, ...), key=None) -> (E, A)``
      (``key`` is required when sampled).
    """
    from mjxcath.algos.export import PARAM_PREFIX

    if mode not in POLICY_MODES:
        raise ValueError(f"load_policy: mode must be one of {POLICY_MODES}, got {mode!r}")
    with np.load(path, allow_pickle=False) as f:
        meta = _checked_meta(f, path)
        flat = {
            k[len(PARAM_PREFIX) :]: f[k].astype(np.float32) for k in f.files if k.startswith(PARAM_PREFIX)
        }
    if mode == "sampled" and not has_distribution(meta):
        raise ValueError(
            f"{path}: a deterministic actor (output_size {meta['output_size']} == action_size "
            f"{meta['action_size']}, e.g. DDPG's) has no action distribution to sample; sampled evaluation "
            "needs a PPO policy (output [loc, std_raw], output_size == 2 * action_size)"
        )
    net_kw = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["network"].items()}
    network = PolicyNetwork(NetworkConfig(**net_kw), int(meta["output_size"]))
    action_size = int(meta["action_size"])

    if mode == "sampled":

        def policy_apply(params: PyTree, obs: PyTree, key: jax.Array | None = None) -> jax.Array:
            if key is None:
                raise ValueError("a sampled policy needs a PRNG key")
            return sample_tanh_normal(network.apply(params, obs), action_size, key)

    else:

        def policy_apply(params: PyTree, obs: PyTree, key: jax.Array | None = None) -> jax.Array:
            del key  # deterministic
            return deterministic_action(network.apply(params, obs), action_size)

    return policy_apply, unflatten_params(flat), meta


# ---------------------------------------------------------------------------------------------- rollout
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
      env: an mjxcath env (``reset``/``step`` contract; ``data.site_xpos`` and ``scene.head_site`` for the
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
        return state.data.site_xpos[:, head_site].astype(jnp.float32)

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
        keys = jax.random.split(key, config.num_episodes)
        return jax.vmap(env.reset)(jnp.concatenate([keys] * config.repeats, axis=0))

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
    head0 = (
        np.zeros((e, 3), np.float32) if head_site is None else np.asarray(init.data.site_xpos[:, head_site])
    )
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


# ---------------------------------------------------------------------------------------------- metrics
def active_mask(done: np.ndarray) -> np.ndarray:
    """Steps that belong to each episode: up to and including the first ``done``. ``(E, T) -> (E, T)`` bool."""
    d = np.asarray(done) > 0.5
    before = np.cumsum(d, axis=1) - d  # dones strictly before t
    return before == 0


def episode_metrics(traj: Trajectory, dt: float) -> dict[str, np.ndarray]:
    """Per-episode numbers, each ``(E,)`` float64.

    ``reward`` (sum over the episode's steps), ``length`` (steps), ``seconds`` (length * dt), ``success`` (0/1:
    the ``success`` metric > 0.5 on some step of the episode), ``ended`` (0/1: ``done`` within the recorded
    steps), ``time_to_target`` (seconds, NaN unless success), ``wall_force`` (mean over steps of the summed
    wall-contact force, N), ``force_per_contact`` (mean of wall_force / num_contacts over steps with contacts,
    N; NaN if none), ``max_force`` (max over steps of ``max_contact_force``, N), ``force_proxy`` (mean) and
    ``force_proxy_max``, ``num_contacts`` (mean), ``path_length`` (m, head displacement summed over the steps
    before the terminal one, see the module docstring), ``final_distance`` and ``min_distance`` (m),
    ``overflow_steps`` (steps with ``contact_overflow``), ``diverged`` (0/1), and where the env reports
    ``head_outside_lumen``: ``outside_lumen`` (0/1: > 0.5 on some step: the wire went through the vessel wall);
    where the trajectory has ``actions``: ``action{j}_mean`` and ``action{j}_abs`` (mean over the episode's steps
    of action j and of its magnitude; for ``navigate`` j = 0 push (+) / pull (-), j = 1 rotate).
    """
    a = active_mask(traj.done)
    af = a.astype(np.float64)
    n = np.maximum(af.sum(axis=1), 1.0)
    m = traj.metrics
    e, t = a.shape
    zeros = np.zeros((e, t))

    def mean_of(k: str) -> np.ndarray:
        return (af * m.get(k, zeros)).sum(axis=1) / n

    def max_of(k: str) -> np.ndarray:
        return np.where(a, m.get(k, zeros), -np.inf).max(axis=1)

    success = (np.where(a, m.get("success", zeros), 0.0) > 0.5).any(axis=1)
    length = af.sum(axis=1)
    done = np.asarray(traj.done) > 0.5
    terminal = a & done
    # head path: segments ending at steps that are in the episode and not terminal (terminal = reset state)
    pts = np.concatenate([traj.head0[:, None], traj.head], axis=1)
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=-1)
    path = (seg * (a & (~terminal | traj.head_final))).sum(axis=1)
    nc = m.get("num_contacts", zeros)
    with_contact = a & (nc > 0)
    per_contact = np.where(with_contact, m.get("wall_force", zeros) / np.where(nc > 0, nc, 1.0), 0.0)
    cnt = with_contact.sum(axis=1)
    last = np.clip(length.astype(int) - 1, 0, t - 1)
    dist = m.get("distance", zeros)
    out = {
        "reward": (af * traj.reward).sum(axis=1),
        "length": length,
        "seconds": length * dt,
        "success": success.astype(np.float64),
        "ended": done.any(axis=1).astype(np.float64),
        "time_to_target": np.where(success, length * dt, np.nan),
        "wall_force": mean_of("wall_force"),
        "force_per_contact": np.where(cnt > 0, per_contact.sum(axis=1) / np.maximum(cnt, 1), np.nan),
        "max_force": max_of("max_contact_force"),
        "force_proxy": mean_of("force_proxy"),
        "force_proxy_max": max_of("force_proxy"),
        "num_contacts": mean_of("num_contacts"),
        "path_length": path,
        "final_distance": dist[np.arange(e), last],
        "min_distance": np.where(a, dist, np.inf).min(axis=1),
        "overflow_steps": (af * m.get("contact_overflow", zeros)).sum(axis=1),
        "diverged": (np.where(a, m.get("diverged", zeros), 0.0) > 0.5).any(axis=1).astype(np.float64),
    }
    if "head_outside_lumen" in m:  # envs without a lumen (probes) have no such column
        out["outside_lumen"] = (
            (np.where(a, m["head_outside_lumen"], 0.0) > 0.5).any(axis=1).astype(np.float64)
        )
    if traj.actions is not None:
        act = np.asarray(traj.actions, np.float64)
        for j in range(act.shape[-1]):
            out[f"action{j}_mean"] = (af * act[..., j]).sum(axis=1) / n
            out[f"action{j}_abs"] = (af * np.abs(act[..., j])).sum(axis=1) / n
    return out


def _mean_std(x: np.ndarray) -> dict[str, float | None]:
    """Mean and (population) std over the finite entries; None when there are none."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(x.mean()), "std": float(x.std()), "n": int(x.size)}


def summarize(ep: dict[str, np.ndarray]) -> dict[str, Any]:
    """Mean +- std over episodes of every per-episode metric (NaNs skipped: ``time_to_target`` is over the
    successful episodes only), plus ``success_rate`` (%) and ``episodes``."""
    out: dict[str, Any] = {k: _mean_std(v) for k, v in ep.items()}
    out["success_rate"] = 100.0 * float(np.mean(ep["success"]))
    out["episodes"] = int(len(ep["success"]))
    return out


def _fmt(s: dict[str, Any], digits: int) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.{digits}g} ± {s['std']:.{digits}g}"


def markdown_table(rows: list[tuple[str, str, dict[str, Any]]]) -> str:
    """Table III layout (arch, algo, reward, mean force, max force, success %, time) plus this project's extra
    columns. ``rows``: ``(arch, algo, summary)`` with ``summary`` from ``summarize``."""
    head = (
        "| arch | algo | episodes | reward | mean force (N) | mean force per contact (N) | max force (N) | "
        "force proxy | success % | time (s) | path length (m) | crossed the wall % |"
    )
    lines = [head, "|" + "---|" * 12]
    for arch, algo, s in rows:
        lines.append(
            f"| {arch} | {algo} | {s['episodes']} | {_fmt(s['reward'], 3)} | {_fmt(s['wall_force'], 3)} | "
            f"{_fmt(s['force_per_contact'], 3)} | {_fmt(s['max_force'], 3)} | {_fmt(s['force_proxy'], 3)} | "
            f"{s['success_rate']:.0f} | {_fmt(s['time_to_target'], 3)} | {_fmt(s['path_length'], 3)} | "
            + ("n/a" if "outside_lumen" not in s else f"{100 * s['outside_lumen']['mean']:.0f}")
            + " |"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ media
def strip_indices(length: int, num: int) -> np.ndarray:
    """``num`` evenly spaced indices in [0, length - 1] (fewer if the episode is shorter). ``-> (n,)`` int."""
    return np.unique(np.linspace(0, max(length - 1, 0), max(1, min(num, length))).round().astype(int))


def save_filmstrip(path: str, images: np.ndarray, times: np.ndarray, title: str = "") -> str:
    """A row of images with ``t = ... s`` under each, as a PNG (matplotlib).

    Args:
      path: PNG path.
      images: (n, H, W) greyscale or (n, H, W, 3) RGB uint8 (a trailing channel of 1 is dropped).
      times: (n,) seconds.
      title: figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    imgs = np.asarray(images)
    if imgs.ndim == 4 and imgs.shape[-1] == 1:
        imgs = imgs[..., 0]
    n = len(imgs)
    fig, axes = plt.subplots(1, n, figsize=(2.1 * n, 2.5), squeeze=False)
    for ax, img, t in zip(axes[0], imgs, times, strict=True):
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=255)
        ax.set_title(f"t = {t:.2f} s", fontsize=9)
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def render_3d(
    model: Any,
    qpos: np.ndarray,
    mocap_pos: np.ndarray,
    lookat: np.ndarray,
    distance: float = 0.32,
    azimuth: float = 135.0,
    elevation: float = -35.0,
    size: int = 320,
    geom_rgba: dict[int, tuple[float, float, float, float]] | None = None,
) -> np.ndarray:
    """MuJoCo offscreen renders of recorded states from an oblique free camera.

    Args:
      model: the env's ``mujoco.MjModel``.
      qpos: (n, nq) recorded joint positions.
      mocap_pos: (nmocap, 3) mocap positions of the episode (the insertion point).
      lookat: (3,) point the camera looks at.
      distance, azimuth, elevation: free-camera placement (m, degrees).
      size: image side (pixels).
      geom_rgba: geom id -> RGBA used for this rendering only (e.g. a translucent vessel wall).
    Returns:
      (n, size, size, 3) uint8 RGB.
    """
    import mujoco

    saved = model.geom_rgba.copy(), model.geom_matid.copy()
    for g, rgba in (geom_rgba or {}).items():
        model.geom_rgba[g] = rgba
        model.geom_matid[g] = -1  # a material's colour would override geom_rgba
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    out = []
    try:
        with mujoco.Renderer(model, size, size) as renderer:
            for q in qpos:
                data.qpos[:] = q
                data.mocap_pos[:] = mocap_pos
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                out.append(renderer.render().copy())
    finally:
        model.geom_rgba[:], model.geom_matid[:] = saved
    return np.stack(out)


def view_of(
    model: Any, geoms: np.ndarray, qpos: np.ndarray, mocap_pos: np.ndarray
) -> tuple[np.ndarray, float]:
    """``(lookat (3,), distance)`` framing the given geoms (e.g. the vessel walls) at a recorded state."""
    import mujoco

    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    data.mocap_pos[:] = mocap_pos
    mujoco.mj_forward(model, data)
    g = np.asarray(geoms, int)
    r = model.geom_rbound[g][:, None]
    lo = (data.geom_xpos[g] - r).min(axis=0)
    hi = (data.geom_xpos[g] + r).max(axis=0)
    return (lo + hi) / 2.0, 0.9 * float(np.linalg.norm(hi - lo))


def pick_episodes(ep: dict[str, np.ndarray]) -> dict[str, int]:
    """Index of the first successful and the first failed episode (keys ``success``/``failure`` when present)."""
    out: dict[str, int] = {}
    for name, want in (("success", 1.0), ("failure", 0.0)):
        idx = np.flatnonzero(ep["success"] == want)
        if idx.size:
            out[name] = int(idx[0])
    return out


def finite_or_none(x: Any) -> Any:
    """JSON-safe copy: NaN/inf floats -> None, numpy scalars/arrays -> Python."""
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_none(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite_or_none(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
