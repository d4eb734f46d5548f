"""The one training loop of the learners: device placement, resume, buffer donation, log/eval/checkpoint
boundaries, final export.

A learner (``mjxcath.algos.ddpg.Learner``, ``mjxcath.algos.ppo.Learner``) gives the loop a small object
(``Learner`` below): a pure ``init(rng) -> TrainState`` and ``train_chunk(ts, n) -> (ts, metrics)`` that runs
``n`` training iterations on device (``scan_chunk`` writes that loop once), the env steps one iteration takes,
the env axes of its state for data parallelism, and its deterministic policy as the params of a
``networks.PolicyNetwork`` (what evaluation runs and ``policy.npz`` holds). A learner may also have
``fresh_start(ts) -> ts``: what a new run adds to ``init`` on the host (demonstrations in replay, an actor from
a policy file), called once before a run that does not resume.

Boundaries are keyed on env steps: a log, eval or checkpoint boundary falls after the iteration whose env
steps pass a multiple of ``log_every``, ``eval_every`` or ``checkpoint_every`` (``chunk_plan``). Every jitted
chunk ends at the next boundary, so a run resumed from a checkpoint (always at a boundary) takes the same
chunks as an uninterrupted one and ends with bit-identical state. Each chunk end reports its ``train/*``
metrics (plus ``eval/*`` at eval boundaries) through ``progress_fn(env_steps, metrics)``. The last iteration
is every kind of boundary: it reports, evaluates, writes ``policy.npz`` and then the final checkpoint. A run
past its ``time_limit_s`` treats the chunk end it has reached as that last iteration and stops there (still a
plan boundary, so resuming it stays exact).

Every chunk end is checked for non-finite losses and learner state (``mjxcath.algos.guard``) before anything
else happens there: a run that diverges reports that chunk (so the log shows it) and stops with
``guard.NonFiniteError``, evaluating, exporting and checkpointing nothing from it; the checkpoints on disk (all
finite) stay, so a non-finite state can never rotate good checkpoints out. A resume restores the newest
checkpoint that reads back whole (``checkpoint.Checkpointer.restore``) and tells the progress callbacks where the
run goes on from (``progress_fn.begin(env_steps)``, if they have it: logs drop what the resumed run logs again).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Protocol

import jax
import jax.numpy as jnp

from mjxcath.algos import acting, guard, sharding
from mjxcath.algos.checkpoint import Checkpointer, restore_checkpoint, save_config
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.evaluation import make_evaluator
from mjxcath.algos.export import export_policy
from mjxcath.algos.logging import ProgressFn, to_floats
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, deterministic_action
from mjxcath.envs.base import Env

PyTree = Any
Metrics = dict[str, jax.Array]
POLICY_FILE = "policy.npz"


class Learner(Protocol):
    """What the loop needs of an algorithm. The training state is a pytree (flax ``struct.dataclass``) with
    int32 scalars ``iteration`` and ``env_steps`` and episode statistics ``stats`` (``acting.EpisodeStats``)."""

    name: str
    """Algorithm name recorded in ``config.json`` (``ddpg``, ``ppo``)."""
    config: Any
    """The algorithm's hyper-parameters (a frozen dataclass), recorded in ``config.json``."""
    env: Env
    """The unbatched training env."""
    num_envs: int
    """Parallel envs stepped together."""
    example_obs: PyTree
    """One unbatched observation's shapes and dtypes (``acting.example_obs``)."""

    @property
    def steps_per_iteration(self) -> int:
        """Env steps (summed over envs) of one training iteration."""
        ...

    @property
    def data_parallel_axes(self) -> Mapping[str, int]:
        """Training-state field -> its env axis (split across devices)."""
        ...

    @property
    def policy_network(self) -> NetworkConfig:
        """Architecture of the deterministic policy's ``PolicyNetwork``."""
        ...

    @property
    def policy_output_size(self) -> int:
        """Its head width (the action is ``tanh(out[..., :action_size])``)."""
        ...

    def init(self, rng: jax.Array) -> Any:
        """Fresh training state."""
        ...

    def train_chunk(self, ts: Any, num_iterations: jax.Array) -> tuple[Any, Metrics]:
        """``num_iterations`` (traced) training iterations on device; ``train/*`` metrics."""
        ...

    def policy_params(self, ts: Any) -> PyTree:
        """``PolicyNetwork(policy_network, policy_output_size)`` params acting on raw observations."""
        ...


# ------------------------------------------------------------------------------------------------------------
# On device: a chunk of iterations


class StartError(ValueError):
    """A new run cannot start from what its config names (``fresh_start``: demonstrations, an initial actor)."""


def trace_once(fn: Callable[..., Any], *args: Any) -> tuple[Callable[..., Any], Any]:
    """``(apply, out_shapes)``: ``fn(*args)`` traced once to a jaxpr. ``apply(*args)`` evaluates that jaxpr, so
    code that needs both the output shapes of a computation (e.g. the zeros of a ``lax.cond``'s other branch, a
    loop's accumulator) and the computation itself traces it once, not twice (tracing the learners' update
    steps is most of a run's start-up time on a CPU). Works inside an outer trace: values ``fn`` closes over
    become the jaxpr's constants."""
    closed, out_shapes = jax.make_jaxpr(fn, return_shape=True)(*args)
    out_tree = jax.tree.structure(out_shapes)
    run = _jaxpr_as_fun(closed)

    def apply(*a: Any) -> Any:
        return jax.tree.unflatten(out_tree, run(*jax.tree.leaves(a)))

    return apply, out_shapes


def _jaxpr_as_fun(closed: Any) -> Callable[..., Any]:
    try:
        from jax.extend.core import jaxpr_as_fun
    except ImportError:  # pragma: no cover - older layouts
        from jax._src.core import jaxpr_as_fun
    return jaxpr_as_fun(closed)


def scan_chunk(
    iteration: Callable[[Any], tuple[Any, Metrics, jax.Array]],
    ts: Any,
    num_iterations: jax.Array,
    totals: tuple[str, ...] = (),
) -> tuple[Any, Metrics]:
    """Run ``iteration(ts) -> (ts, metrics, weight)`` ``num_iterations`` times (a traced count: chunks of any
    length share one compilation).

    Returns ``train/<k>`` for every metric: its ``weight``-weighted mean over the iterations (e.g. weight 0 for
    an iteration that made no update), or its sum for keys in ``totals``; plus the episode statistics of
    ``ts.stats`` since the previous chunk, whose aggregates are then reset.
    """
    step, shapes = trace_once(iteration, ts)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, jnp.float32), shapes[1])

    def body(_: jax.Array, carry: tuple[Any, Metrics, jax.Array]) -> tuple[Any, Metrics, jax.Array]:
        ts, acc, total_weight = carry
        ts, m, weight = step(ts)
        weight = jnp.asarray(weight, jnp.float32)
        acc = {
            k: acc[k] + (v.astype(jnp.float32) if k in totals else weight * v.astype(jnp.float32))
            for k, v in m.items()
        }
        return ts, acc, total_weight + weight

    ts, acc, weight = jax.lax.fori_loop(0, num_iterations, body, (ts, zeros, jnp.zeros((), jnp.float32)))
    metrics = {f"train/{k}": v if k in totals else v / jnp.maximum(weight, 1.0) for k, v in acc.items()}
    metrics |= acting.summarize_episode_stats(ts.stats, "train/")
    return ts.replace(stats=acting.reset_episode_aggregates(ts.stats)), metrics


# ------------------------------------------------------------------------------------------------------------
# The boundary rule


def num_iterations(total_steps: int, steps_per_iteration: int) -> int:
    """Training iterations for ``total_steps`` env steps (rounded up, at least 1)."""
    return max(1, math.ceil(total_steps / steps_per_iteration))


@dataclasses.dataclass(frozen=True)
class ChunkEnd:
    """Where a jitted chunk ends and what happens there."""

    iteration: int
    """Iterations done at the end of the chunk."""
    env_steps: int
    """Env steps done (``iteration * steps_per_iteration``): the step reported, evaluated and checkpointed."""
    evaluate: bool
    """An eval boundary (or the end of training)."""
    checkpoint: bool
    """A checkpoint boundary (or the end of training)."""
    final: bool
    """The last iteration of the run."""


def _next_crossing(iteration: int, steps_per_iteration: int, every: int) -> int:
    """The first iteration after ``iteration`` whose env steps reach the next multiple of ``every``."""
    k = (iteration * steps_per_iteration) // every + 1
    return -(-k * every // steps_per_iteration)


def chunk_plan(loop: LoopConfig, steps_per_iteration: int, start: int = 0) -> Iterator[ChunkEnd]:
    """The chunk ends from iteration ``start`` to the end of training.

    A boundary of interval ``every`` (env steps; 0 = none) falls after each iteration whose env steps pass a
    multiple of ``every``; a chunk ends at every log, eval or checkpoint boundary and at the last iteration. The
    plan from any chunk end is the tail of the plan from 0, which is what makes resuming exact.
    """
    s = steps_per_iteration
    total = num_iterations(loop.total_steps, s)
    intervals = [e for e in (loop.log_every, loop.eval_every, loop.checkpoint_every) if e > 0]
    it = start
    while it < total:
        nxt = min([total] + [_next_crossing(it, s, e) for e in intervals])
        crossed = lambda every, a=it, b=nxt: every > 0 and (b * s) // every > (a * s) // every
        final = nxt == total
        yield ChunkEnd(
            nxt, nxt * s, crossed(loop.eval_every) or final, crossed(loop.checkpoint_every) or final, final
        )
        it = nxt


# ------------------------------------------------------------------------------------------------------------
# Host loop


def make_policy_apply(
    network: NetworkConfig, output_size: int, action_size: int
) -> Callable[[PyTree, PyTree], jax.Array]:
    """The deterministic policy of ``PolicyNetwork(network, output_size)`` params:
    ``(params, obs (B, ...)) -> tanh(out[..., :action_size]) (B, A)``."""
    module = PolicyNetwork(network, output_size)
    return lambda params, obs: deterministic_action(module.apply(params, obs), action_size)


def env_record(env: Env) -> dict[str, Any] | None:
    """The env's own config as a dict (a navigation env's ``NavConfig``), recorded in ``policy.npz``; None for
    envs without a dataclass ``config`` (probes)."""
    cfg = getattr(env, "config", None)
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return dataclasses.asdict(cfg)
    return None


def export_learner_policy(path: str, learner: Learner, ts: Any) -> str:
    """Write the learner's deterministic policy in ``ts`` to ``path`` (``policy.npz``, with the env's config)."""
    return export_policy(
        path,
        learner.policy_network,
        jax.device_get(learner.policy_params(ts)),
        learner.env.action_size,
        learner.example_obs,
        learner.policy_output_size,
        env=env_record(learner.env),
    )


def train(
    learner: Learner,
    loop: LoopConfig,
    *,
    run_dir: str | None = None,
    progress_fn: ProgressFn | None = None,
    eval_env: Env | None = None,
    resume: bool = False,
) -> tuple[PyTree, dict[str, float]]:
    """Train ``learner`` for ``loop.total_steps`` env steps (rounded up to whole iterations).

    Args:
      learner: the algorithm (``Learner``).
      loop: run settings: seed, budget, devices, boundaries, evaluation, checkpoints.
      run_dir: where ``config.json`` (algorithm and loop configs merged into what the file holds),
        ``checkpoints/`` and ``policy.npz`` go (None: nothing is written).
      progress_fn: called ``(env_steps, metrics)`` at every chunk end with ``train/*`` floats, and ``eval/*``
        ones at eval boundaries; its ``begin(env_steps)``, if it has one, first, with the step the run starts
        or resumes from.
      eval_env: env of the deterministic evaluation (default the training env).
      resume: continue from the newest checkpoint in ``run_dir`` if there is one; the run ends with the same
        state as an uninterrupted one. A finished run resumed with a larger ``total_steps`` goes on.
    Returns:
      ``(policy_params, metrics)``: host params of ``PolicyNetwork(learner.policy_network,
      learner.policy_output_size)`` and the last value of every metric reported, with ``loop/env_steps`` (the
      env steps trained) and ``loop/time_limited`` (1.0 if the run stopped at ``loop.time_limit_s``).
    Raises:
      guard.NonFiniteError: a loss or the learner's state stopped being finite (nothing saved from it).
      checkpoint.CheckpointError: ``resume`` and none of the run's checkpoints can be read.
    """
    started = time.monotonic()
    s = learner.steps_per_iteration
    ts = jax.jit(learner.init)(jax.random.PRNGKey(loop.seed))
    ckpt = None
    if run_dir is not None:
        save_config(run_dir, learner.config, learner.name, loop)
        ckpt = Checkpointer(run_dir, max_to_keep=loop.checkpoints_to_keep)
    resuming = resume and ckpt is not None and ckpt.latest_step() is not None
    if not resuming and hasattr(learner, "fresh_start"):  # optional: a new run's demos, initial actor, ...
        ts = learner.fresh_start(ts)
    num_devices = sharding.resolve_num_devices(loop.num_devices)
    # data parallel: env axis split across devices, the rest replicated (None: the plain single-device path)
    ts, out_shardings = sharding.data_parallel(
        ts, num_devices, loop.num_envs, learner.data_parallel_axes, always=loop.mesh_always
    )
    if resuming:
        ts = ckpt.restore(ts)
    # an init may share arrays between leaves (params and targets): a buffer of its own for each, so donation works
    ts = sharding.distinct_buffers(ts, out_shardings)
    jit_kw = {} if out_shardings is None else {"out_shardings": out_shardings}
    chunk_fn = jax.jit(learner.train_chunk, donate_argnums=0, **jit_kw)
    evaluator = None
    value = getattr(
        learner, "value", None
    )  # optional: the learner's value of its policy (critic calibration)
    if loop.eval_episodes > 0:
        apply = make_policy_apply(learner.policy_network, learner.policy_output_size, learner.env.action_size)
        evaluator = make_evaluator(
            eval_env or learner.env,
            apply,
            loop.eval_episodes,
            loop.eval_max_steps,
            gamma=getattr(learner, "discount", None),
            value_fn=value,
        )
    eval_key = jax.random.PRNGKey(loop.seed + 1)  # evaluation never draws from the training rng
    it = start = int(ts.iteration)
    begin = getattr(progress_fn, "begin", None)
    if begin is not None:
        begin(start * s)  # the env steps the run goes on from (0: from scratch)
    state_check = guard.make_state_check(learner.data_parallel_axes)
    metrics: dict[str, float] = {"loop/env_steps": float(start * s), "loop/time_limited": 0.0}
    try:
        for end in chunk_plan(loop, s, start):
            ts, m = chunk_fn(ts, jnp.int32(end.iteration - it))
            it = end.iteration
            report = to_floats(m)
            bad = guard.check(state_check, ts, report)
            if bad:  # report the chunk (the log shows the divergence), then stop before saving anything
                if progress_fn is not None:
                    progress_fn(end.env_steps, report)
                raise guard.NonFiniteError(
                    end.env_steps, bad, ckpt.latest_step() if ckpt is not None else None, run_dir
                )
            out_of_time = loop.time_limit_s > 0 and time.monotonic() - started >= loop.time_limit_s
            if out_of_time and not end.final:  # this chunk end becomes the run's last one
                end = dataclasses.replace(end, evaluate=True, checkpoint=True, final=True)
                metrics["loop/time_limited"] = 1.0
            metrics["loop/env_steps"] = float(end.env_steps)
            if evaluator is not None and end.evaluate:
                params = learner.policy_params(ts)
                key = jax.random.fold_in(eval_key, end.env_steps)
                report |= to_floats(evaluator(params, key, ts if value is not None else None))
            metrics.update(report)
            if progress_fn is not None:
                progress_fn(end.env_steps, report)
            if ckpt is not None and end.checkpoint:
                if end.final:  # the policy first: the final checkpoint (a replay buffer) can take a while
                    export_learner_policy(os.path.join(run_dir, POLICY_FILE), learner, ts)
                ckpt.save(end.env_steps, ts)
            if end.final:
                break
        if ckpt is not None and start >= num_iterations(loop.total_steps, s):
            export_learner_policy(os.path.join(run_dir, POLICY_FILE), learner, ts)  # a finished run resumed
    finally:
        if ckpt is not None:
            ckpt.close()
    return jax.device_get(learner.policy_params(ts)), metrics


#: Fields of a training state sized by the env batch (env states, replay, per-env noise and episode statistics).
ROLLOUT_FIELDS = ("env_state", "buffer", "noise", "stats")


def restore_state(learner: Learner, run_dir: str, step: int | None = None) -> Any:
    """The learner's part of the training state of checkpoint ``step`` (default newest) of ``run_dir``,
    restored on the default device whatever device count wrote it: parameters, optimiser states, normalisers,
    counters and rng. The fields sized by the env batch (``ROLLOUT_FIELDS``) are neither read nor allocated and
    come back as None, so a run restores on an env of any batch size (MuJoCo Warp's contact arrays are sized
    for the whole batch) without reading its replay. A run goes on from its full state with ``train(resume=)``."""
    abstract = sharding.on_default_device(jax.eval_shape(learner.init, jax.random.PRNGKey(0)))
    skip = tuple(f for f in ROLLOUT_FIELDS if hasattr(abstract, f))
    ts = restore_checkpoint(run_dir, abstract, step, skip=skip)
    return dataclasses.replace(ts, **dict.fromkeys(skip)) if skip else ts


def restore_policy(
    learner: Learner, run_dir: str, step: int | None = None
) -> tuple[NetworkConfig, PyTree, int]:
    """``(network_config, policy_params, output_size)`` of checkpoint ``step`` (default newest) of ``run_dir``,
    restored on the default device whatever device count wrote it."""
    ts = restore_state(learner, run_dir, step)
    return learner.policy_network, jax.device_get(learner.policy_params(ts)), learner.policy_output_size
