"""Demonstrations: recorded episodes as ``acting.Transition`` rows, in one ``.npz`` per file.

A demonstration is what a replay buffer holds, time-major: leaves ``(T, E, ...)`` (E env columns, each a run of
consecutive steps of one env; 1 for a keyboard session) of ``obs``, ``action`` (the action the env applied),
``reward``, ``done``, ``terminated``, ``next_obs`` (the true next observation, before any reset) and ``extras``
(``expert_action``: what the scripted expert asked for, before exploration noise; ``success``: 1 where the
step reached the target). The file stores each leaf under its path (``obs/pixels``, ``action``,
``extras/success``, ...) and a JSON ``meta``: the env's ``NavConfig`` (``env``), who or what made it
(``source``) and, for pixel envs recorded by ``record_expert``, ``"stored_obs": "render_state"`` (the pixels
are kept as the env's compact render states, 1/16 of the bytes, and re-rendered with
``env.render_from_state``: ``observations``).

``replay_rows`` refolds demonstrations into the ``(T', num_envs)`` rows of a learner's replay buffer;
``successful`` marks the steps of episodes that reached the target (what behaviour cloning fits).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxcath.algos.acting import (
    ObsCodec,
    Transition,
    applied_action,
    batched_reset,
    batched_step,
    make_obs_codec,
    make_transition,
)
from mjxcath.envs.base import Env, State

FIELDS = ("obs", "action", "reward", "done", "terminated", "next_obs")
#: ``meta["stored_obs"]`` of a demonstration whose pixels are stored as render states.
RENDER_STATE = "render_state"
#: Steps rendered at once when a demonstration's render states become images.
RENDER_CHUNK = 4096


def stack_steps(steps: Sequence[dict[str, Any]]) -> Transition:
    """Rows ``[{obs, action, reward, done, terminated, next_obs}, ...]`` of one env -> a ``Transition`` with
    leaves ``(T, 1, ...)``."""
    if not steps:
        raise ValueError("a demonstration needs at least one step")

    def col(key: str) -> Any:
        first = steps[0][key]
        if isinstance(first, dict):
            return {k: np.stack([np.asarray(s[key][k]) for s in steps])[:, None] for k in first}
        return np.stack([np.asarray(s[key]) for s in steps])[:, None]

    return Transition(
        obs=col("obs"),
        action=col("action").astype(np.float32),
        reward=col("reward").astype(np.float32),
        done=col("done").astype(np.float32),
        terminated=col("terminated").astype(np.float32),
        next_obs=col("next_obs"),
        extras={},
    )


def save_demo(path: str | os.PathLike, demo: Transition, meta: dict[str, Any] | None = None) -> str:
    """Write ``demo`` (leaves ``(T, E, ...)``) and ``meta`` to ``path`` (``.npz``), atomically; returns the path."""
    arrays: dict[str, np.ndarray] = {}
    for name in (*FIELDS, "extras"):
        value = getattr(demo, name)
        if isinstance(value, dict):
            arrays |= {f"{name}/{k}": np.asarray(v) for k, v in value.items()}
        else:
            arrays[name] = np.asarray(value)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".", suffix=".tmp.npz", dir=folder)  # a writer of its own
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, meta=np.asarray(json.dumps(meta or {})), **arrays)
        os.replace(tmp, path)  # whole or not at all
    except BaseException:
        os.unlink(tmp)
        raise
    return path


def load_demo(path: str | os.PathLike) -> tuple[Transition, dict[str, Any]]:
    """``(demo, meta)`` of a file ``save_demo`` wrote."""
    with np.load(os.fspath(path)) as f:
        keys = set(f.files)
        missing = [n for n in FIELDS if n not in keys and not any(k.startswith(n + "/") for k in keys)]
        if missing or "meta" not in keys:
            raise ValueError(f"{path} is not a demonstration file: it lacks {missing or ['meta']}")
        meta = json.loads(str(f["meta"]))
        parts: dict[str, Any] = {}
        for name in (*FIELDS, "extras"):
            if name in keys:
                parts[name] = f[name]
            else:
                parts[name] = {k.split("/", 1)[1]: f[k] for k in keys if k.startswith(name + "/")}
    return Transition(**parts), meta


def demo_files(paths: Sequence[str | os.PathLike]) -> list[str]:
    """The demonstration files of ``paths``: files, or folders whose ``*.npz`` files are taken in name order
    (unfinished writes, ``.*.tmp.npz``, left out). A path that does not exist, or a folder without one, is a
    ``FileNotFoundError``."""
    if not paths:
        raise FileNotFoundError("no demonstration file or folder given")
    files: list[str] = []
    for p in map(os.fspath, paths):
        if os.path.isdir(p):
            found = sorted(
                os.path.join(p, f) for f in os.listdir(p) if f.endswith(".npz") and not f.endswith(".tmp.npz")
            )
            if not found:
                raise FileNotFoundError(f"no demonstration files (*.npz) in folder {p}")
            files += found
        elif os.path.isfile(p):
            files.append(p)
        else:
            raise FileNotFoundError(f"demonstration file or folder {p} does not exist")
    return files


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The ``meta`` of a demonstration file, without reading its arrays."""
    try:
        with np.load(os.fspath(path)) as f:
            if "meta" not in f.files or "action" not in f.files:
                raise ValueError(f"{path} is not a demonstration file (no meta or action)")
            return json.loads(str(f["meta"]))
    except (OSError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path} is not a readable demonstration file: {exc}") from None


def load_demos(paths: Sequence[str | os.PathLike]) -> list[tuple[Transition, dict[str, Any]]]:
    """Every demonstration of ``paths`` (``demo_files``), with its meta."""
    return [load_demo(f) for f in demo_files(paths)]


def columns(demo: Transition) -> list[Transition]:
    """The env columns of ``demo`` (leaves ``(T, E, ...)``) as E demonstrations of leaves ``(T, ...)``, each ending
    an episode at its last step (a last step that did not end one is marked a truncation: ``done`` 1,
    ``terminated`` as it was, so n-step returns stop there and bootstrap from its ``next_obs``)."""
    out = []
    for e in range(np.shape(demo.done)[1]):
        col = jax.tree.map(lambda x, e=e: np.asarray(x)[:, e], demo)
        done = col.done.copy()
        done[-1] = 1.0
        out.append(col.replace(done=done))
    return out


def replay_rows(demos: Sequence[Transition], num_envs: int) -> Transition:
    """Demonstrations (leaves ``(T_i, E_i, ...)``) refolded into replay rows ``(T', num_envs, ...)``.

    Their columns are laid end to end (each ending an episode: ``columns``) and the stream is cut into
    ``num_envs`` runs of ``T' = total // num_envs`` consecutive steps (the last ``total % num_envs`` steps are
    left out); the last step of each run is marked a truncation, so no n-step window reaches across a cut."""
    cols = [c for d in demos for c in columns(d)]
    if not cols:
        raise ValueError("no demonstrations to insert")
    stream = jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *cols)
    total = np.shape(stream.done)[0]
    per_env = total // num_envs
    if per_env < 1:
        raise ValueError(
            f"the demonstrations hold {total} steps, fewer than the {num_envs} envs of the replay buffer's rows"
        )
    rows = jax.tree.map(
        lambda x: np.swapaxes(x[: per_env * num_envs].reshape(num_envs, per_env, *x.shape[1:]), 0, 1), stream
    )
    done = rows.done.copy()
    done[-1] = 1.0
    return rows.replace(done=done)


#: ``NavConfig`` fields that must agree between a demonstration's env and a learner's: they fix what the
#: observations show, what the rewards pay and which steps terminate. (The episode caps may differ: a cap only
#: moves where a truncation falls, and truncated steps bootstrap.)
SAME_TASK = (
    "phantom",
    "target",
    "sim",
    "obs_type",
    "image_size",
    "frame_stack",
    "proprio",
    "draw_target",
    "min_wire_px",
    "delta",
    "shaping",
    "shaping_gamma",
    "divergence",
    "lumen_exit_penalty",
    "force_penalty",
    "arch_pool",
    "arch_pool_seed",
    "arch_pool_types",
    "arch_pool_extra",
    "pool_view",
)


def check_same_task(meta: dict[str, Any], env: Env, where: str = "demonstration") -> None:
    """``ValueError`` naming the fields where ``meta["env"]`` (the env a demonstration was recorded on) and a
    navigation ``env``'s config differ in ``SAME_TASK`` (envs without a ``NavConfig`` are not checked; a target
    left at None is the phantom's first)."""
    config, recorded = getattr(env, "config", None), meta.get("env")
    if config is None or not isinstance(recorded, dict):
        return
    default_target = getattr(env, "target_name", None)

    def value(cfg: Any, k: str) -> Any:
        v = cfg.get(k) if isinstance(cfg, dict) else getattr(cfg, k)
        return default_target if k == "target" and v is None else json_form(v)

    differ = [
        f"{k}: recorded {recorded[k]!r}, this env {getattr(config, k)!r}"
        for k in SAME_TASK
        if k in recorded and hasattr(config, k) and value(recorded, k) != value(config, k)
    ]
    if differ:
        raise ValueError(f"the {where} was recorded on another task ({'; '.join(differ)})")


def json_form(v: Any) -> Any:
    """``v`` as a config read back from JSON holds it (tuples as lists), for comparing the two."""
    return list(v) if isinstance(v, list | tuple) else v


def buffer_rows(
    loaded: Sequence[tuple[Transition, dict[str, Any]]], env: Env, codec: ObsCodec, buffer: Any
) -> Any:
    """The demonstrations ``load_demos`` returned as rows for ``buffer`` (a ``replay.ReplayBuffer`` of
    ``Transition`` rows with no extras, stored by ``codec``): checked against ``env``'s task
    (``check_same_task``), observations in the codec's stored form, refolded to its env columns
    (``replay_rows``). Errors say what differs."""
    converted = []
    for demo, meta in loaded:
        check_same_task(meta, env)
        stored = meta.get("stored_obs") == RENDER_STATE
        if codec.compact and not stored:
            raise ValueError(
                "the replay buffer stores render states (replay_compact_pixels) and a demonstration stores "
                "images: record it with scripts/record_demos.py (render states), or train with "
                "--no-replay-compact-pixels"
            )
        demo = demo.replace(extras={})
        if stored and not codec.compact:
            demo = rendered(demo, meta, env.render_from_state, codec.pixels_key)
        converted.append(demo)
    rows = replay_rows(converted, buffer.num_envs)
    want = jax.tree.map(lambda x: tuple(x.shape[2:]), buffer.data)
    got = jax.tree.map(lambda x: tuple(np.shape(x)[2:]), rows)
    if jax.tree.structure(want) != jax.tree.structure(got) or want != got:
        raise ValueError(
            f"the demonstrations' steps ({got}) are not shaped like the replay buffer's ({want}): record them "
            "on the env this run trains on"
        )
    if np.shape(rows.done)[0] > buffer.num_rows:
        raise ValueError(
            f"the demonstrations hold {np.shape(rows.done)[0] * buffer.num_envs} steps, more than the replay "
            f"buffer's {buffer.num_rows * buffer.num_envs}: use fewer or a larger replay_size"
        )
    return rows


def successful(demo: Transition) -> np.ndarray:
    """``(T, E)`` float32: 1 for the steps of episodes that end by reaching the target (``extras["success"]``,
    else a terminating step with a positive reward: eq. (1)'s bonus), 0 for the others and for the steps after
    a column's last ended episode."""
    done = np.asarray(demo.done) > 0
    if "success" in demo.extras:
        won = np.asarray(demo.extras["success"]) > 0
    else:
        won = (np.asarray(demo.terminated) > 0) & (np.asarray(demo.reward) > 0)
    keep = np.zeros(done.shape, np.float32)
    for e in range(done.shape[1]):
        flag = 0.0
        for t in range(done.shape[0] - 1, -1, -1):  # backwards: a step inherits its episode's outcome
            if done[t, e]:
                flag = float(won[t, e])
            keep[t, e] = flag
    return keep


def observations(demo_obs: Any, meta: dict[str, Any], render_fn: Any, pixels_key: str = "pixels") -> Any:
    """Network-ready observations (leaves ``(N, ...)``) of stored demonstration observations: render states
    re-rendered with ``render_fn`` (``env.render_from_state``) where ``meta`` says they are stored so."""
    if meta.get("stored_obs") != RENDER_STATE:
        return demo_obs
    codec = ObsCodec(compact=True, render_fn=render_fn, pixels_key=pixels_key)
    decode = jax.jit(lambda o: codec.decode(o, batch_ndim=1))
    n = jax.tree.leaves(demo_obs)[0].shape[0]
    chunks = [  # a few thousand images at a time: the whole recording at once would not fit a GPU
        jax.device_get(decode(jax.tree.map(lambda x, i=i: x[i : i + RENDER_CHUNK], demo_obs)))
        for i in range(0, n, RENDER_CHUNK)
    ]
    return jax.tree.map(lambda *xs: np.concatenate(xs, axis=0), *chunks)


def rendered(
    demo: Transition, meta: dict[str, Any], render_fn: Any, pixels_key: str = "pixels"
) -> Transition:
    """``demo`` (leaves ``(T, E, ...)``) with its observations and next observations as images
    (``observations``)."""
    lead = np.shape(demo.done)

    def images(tree: Any) -> Any:
        flat = jax.tree.map(lambda x: np.reshape(x, (-1, *np.shape(x)[2:])), tree)
        out = observations(flat, meta, render_fn, pixels_key)
        return jax.tree.map(lambda x: np.reshape(x, (*lead, *np.shape(x)[1:])), out)

    return demo.replace(obs=images(demo.obs), next_obs=images(demo.next_obs))


def record_expert(
    env: Env,
    act_fn: Callable[[State, Any], tuple[jax.Array, Any]],
    memory0: Any,
    rng: jax.Array,
    num_envs: int,
    num_steps: int,
    *,
    noise_std: float = 0.0,
    compact: bool = True,
) -> Transition:
    """``num_steps`` steps of ``num_envs`` envs driven by an expert (``act_fn(state, memory) -> (action,
    memory)`` for one env, e.g. ``mjxcath.envs.expert.ScriptedExpert.act``; ``memory0`` its initial memory) with
    Gaussian noise of std ``noise_std`` on the executed action; the env auto-resets ended episodes.

    Returns the transitions, leaves ``(num_steps, num_envs, ...)``: ``action`` the action applied (noise
    included: what the rewards followed), ``extras["expert_action"]`` the expert's own (what behaviour cloning
    fits, so the demonstrations also show how the expert recovers from the noise's drift) and
    ``extras["success"]``. With ``compact``, a pixel env's images are stored as render states
    (``meta["stored_obs"] = RENDER_STATE`` for ``save_demo``)."""
    if num_envs < 1 or num_steps < 1:
        raise ValueError(
            f"record_expert needs num_envs >= 1 and num_steps >= 1, got {num_envs} and {num_steps}"
        )
    if noise_std < 0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")
    codec = make_obs_codec(env, compact)
    k_reset, k_noise = jax.random.split(rng)
    act = jax.vmap(act_fn)

    def body(carry: tuple[State, Any], key: jax.Array) -> tuple[Any, Transition]:
        state, memory = carry
        wanted, memory = act(state, memory)
        executed = applied_action(env, wanted + noise_std * jax.random.normal(key, wanted.shape))
        nxt = batched_step(env, state, executed)
        extras = {"expert_action": applied_action(env, wanted), "success": nxt.metrics["success"]}
        return (nxt, memory), make_transition(codec, state, executed, nxt, extras)

    state = batched_reset(env, k_reset, num_envs)
    memory = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs, *jnp.shape(x))), memory0)
    _, rows = jax.lax.scan(body, (state, memory), jax.random.split(k_noise, num_steps))
    return jax.device_get(rows)
