"""The training loop (``mjxcath.algos.loop``): the boundary rule, what happens at each boundary, resume and
extension, the finiteness guard and damaged checkpoints, on a stub learner that only counts (fast), and the
progress bar's display."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from helpers import corrupt_checkpoint

from mjxcath.algos import acting, guard, loop
from mjxcath.algos.checkpoint import CheckpointError, latest_checkpoint, load_loop_config
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.logging import ProgressBar
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork
from mjxcath.envs.base import Env, State
from mjxcath.envs.probes import BanditEnv

# ---- the boundary rule ----


def _ends(plan: list[loop.ChunkEnd], what: str) -> list[int]:
    return [e.env_steps for e in plan if getattr(e, what)]


def test_chunks_end_at_every_boundary_keyed_on_env_steps() -> None:
    run = LoopConfig(total_steps=96, log_every=16, eval_every=48, checkpoint_every=32)
    plan = list(loop.chunk_plan(run, 8))
    assert [e.env_steps for e in plan] == [16, 32, 48, 64, 80, 96]
    assert [e.iteration for e in plan] == [2, 4, 6, 8, 10, 12]
    assert _ends(plan, "evaluate") == [48, 96] and _ends(plan, "checkpoint") == [32, 64, 96]
    assert _ends(plan, "final") == [96]
    # intervals that are no multiple of the iteration: the boundary is the iteration that passes the multiple
    run = LoopConfig(total_steps=100, log_every=20, eval_every=0, checkpoint_every=50)
    plan = list(loop.chunk_plan(run, 12))
    assert [e.env_steps for e in plan] == [24, 48, 60, 84, 108]  # 9 iterations cover 100 steps
    assert _ends(plan, "checkpoint") == [60, 108] and _ends(plan, "evaluate") == [108]  # eval 0: at the end
    for before, end in zip([0] + [e.env_steps for e in plan], plan, strict=False):
        assert end.env_steps // 20 > before // 20 or end.final
    # 0 everywhere: one chunk
    assert [e.iteration for e in loop.chunk_plan(LoopConfig(total_steps=7, log_every=0), 2)] == [4]


def test_a_resumed_plan_is_the_tail_of_the_plan() -> None:
    run = LoopConfig(total_steps=1000, log_every=30, eval_every=70, checkpoint_every=110)
    plan = list(loop.chunk_plan(run, 7))
    for i, end in enumerate(plan):
        assert list(loop.chunk_plan(run, 7, end.iteration)) == plan[i + 1 :]
    # a finished run extended (resumed with a larger total_steps) joins the longer run's plan after its old end
    longer = dataclasses.replace(run, total_steps=2000)
    tail = [e for e in loop.chunk_plan(longer, 7) if e.iteration > plan[-1].iteration]
    assert list(loop.chunk_plan(longer, 7, plan[-1].iteration)) == tail


# ---- the host loop on a stub learner ----


@struct.dataclass
class _State:
    params: Any
    env_state: State
    stats: acting.EpisodeStats
    rng: jax.Array
    env_steps: jax.Array
    iteration: jax.Array


@dataclasses.dataclass(frozen=True)
class _Hyper:
    """No hyper-parameters."""


@dataclasses.dataclass(frozen=True, eq=False)
class _Counter:
    """A learner that steps its envs with zero actions and adds 1 to its policy's head bias per iteration."""

    env: Env
    num_envs: int
    name: str = "counter"
    config: _Hyper = _Hyper()
    example_obs: Any = None
    policy_network: NetworkConfig = NetworkConfig(hidden=(4,))
    policy_output_size: int = 2
    data_parallel_axes: Any = dataclasses.field(default_factory=lambda: {"env_state": 0, "stats": 0})

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs

    def init(self, rng: jax.Array) -> _State:
        env_state = acting.batched_reset(self.env, rng, self.num_envs)
        params = PolicyNetwork(self.policy_network, 2).init(rng, jnp.zeros((1, 2)))
        z = jnp.zeros((), jnp.int32)
        return _State(params, env_state, acting.init_episode_stats(env_state), rng, z, z)

    def _iteration(self, ts: _State) -> tuple[_State, dict[str, jax.Array], jax.Array]:
        nxt = acting.batched_step(self.env, ts.env_state, jnp.zeros((self.num_envs, 2)))
        params = jax.tree_util.tree_map_with_path(
            lambda p, x: x + 1.0 if "head" in jax.tree_util.keystr(p) and x.ndim == 1 else x, ts.params
        )
        ts = ts.replace(
            params=params,
            env_state=nxt,
            stats=acting.update_episode_stats(ts.stats, nxt),
            env_steps=ts.env_steps + self.num_envs,
            iteration=ts.iteration + 1,
        )
        return ts, {"iterations": jnp.float32(1.0)}, jnp.float32(1.0)

    def train_chunk(self, ts: _State, n: jax.Array) -> tuple[_State, dict[str, jax.Array]]:
        return loop.scan_chunk(self._iteration, ts, n, totals=("iterations",))

    def policy_params(self, ts: _State) -> Any:
        return ts.params


RUN = LoopConfig(
    total_steps=96, num_envs=8, log_every=16, eval_every=48, checkpoint_every=32, eval_episodes=2,
    eval_max_steps=2, checkpoints_to_keep=10,
)  # fmt: skip


def _train(run_dir: str, run: LoopConfig = RUN, resume: bool = False) -> tuple[list, Any]:
    calls: list[tuple[int, dict[str, float]]] = []
    learner = _Counter(BanditEnv(), run.num_envs, example_obs=np.zeros(2, np.float32))
    params, _ = loop.train(
        learner, run, run_dir=run_dir, resume=resume, progress_fn=lambda s, m: calls.append((s, m))
    )
    return calls, params


def _bias(params: Any) -> float:
    return float(np.asarray(params["params"]["head"]["bias"])[0])


def _checkpoints(run_dir: str) -> list[int]:
    return sorted(int(d) for d in os.listdir(os.path.join(run_dir, "checkpoints")) if d.isdigit())


def test_loop_reports_evaluates_and_checkpoints_at_the_boundaries(tmp_path: Any) -> None:
    run_dir = str(tmp_path / "run")
    calls, params = _train(run_dir)
    assert [s for s, _ in calls] == [16, 32, 48, 64, 80, 96]
    assert [m["train/iterations"] for _, m in calls] == [2.0] * 6  # chunk lengths
    assert [s for s, m in calls if "eval/episode_reward" in m] == [48, 96]
    assert all(m["train/episodes"] == 16.0 for _, m in calls)  # bandit: 8 episodes per iteration
    assert _checkpoints(run_dir) == [32, 64, 96]
    assert _bias(params) == pytest.approx(12.0, abs=0.02)  # 12 iterations (head bias init is ~0)
    assert load_loop_config(run_dir) == RUN and os.path.exists(os.path.join(run_dir, "policy.npz"))


def test_loop_resume_takes_the_same_chunks_and_extends(tmp_path: Any) -> None:
    run_dir = str(tmp_path / "run")
    straight, params = _train(run_dir)
    for step in (64, 96):  # a run killed after its checkpoint at 32
        shutil.rmtree(os.path.join(run_dir, "checkpoints", str(step)))
    os.remove(os.path.join(run_dir, "policy.npz"))
    resumed, again = _train(run_dir, resume=True)
    assert [(s, m["train/iterations"]) for s, m in resumed] == [
        (s, m["train/iterations"]) for s, m in straight[2:]
    ]
    assert _bias(again) == _bias(params) and os.path.exists(os.path.join(run_dir, "policy.npz"))
    # a finished run resumed: nothing to train, the policy written again
    os.remove(os.path.join(run_dir, "policy.npz"))
    done, same = _train(run_dir, resume=True)
    assert done == [] and _bias(same) == _bias(params) and os.path.exists(os.path.join(run_dir, "policy.npz"))
    # a larger total_steps extends the run from its last checkpoint
    longer = dataclasses.replace(RUN, total_steps=160)
    more, extended = _train(run_dir, longer, resume=True)
    assert [s for s, _ in more] == [112, 128, 144, 160]
    assert latest_checkpoint(run_dir) == 160 and _bias(extended) == pytest.approx(_bias(params) + 8)
    assert load_loop_config(run_dir).total_steps == 160


def test_a_run_past_its_time_limit_stops_at_a_boundary_usable_and_resumable(tmp_path: Any) -> None:
    """A 1e-9 s allowance: the first chunk end (16) becomes the last one (evaluated, exported, checkpointed);
    resuming without an allowance ends bit-identical to the uninterrupted run."""
    _, straight = _train(str(tmp_path / "straight"))
    run_dir = str(tmp_path / "run")
    learner = _Counter(BanditEnv(), RUN.num_envs, example_obs=np.zeros(2, np.float32))
    calls: list[tuple[int, dict[str, float]]] = []
    limited = dataclasses.replace(RUN, time_limit_s=1e-9)
    _, metrics = loop.train(learner, limited, run_dir=run_dir, progress_fn=lambda s, m: calls.append((s, m)))
    assert [s for s, _ in calls] == [16] and "eval/episode_reward" in calls[0][1]
    assert metrics["loop/time_limited"] == 1.0 and metrics["loop/env_steps"] == 16.0
    assert _checkpoints(run_dir) == [16] and os.path.exists(os.path.join(run_dir, "policy.npz"))
    more, again = _train(run_dir, resume=True)
    assert [s for s, _ in more] == [32, 48, 64, 80, 96] and _bias(again) == _bias(straight)


# ---- display ----


def test_progress_bar_never_shows_nan() -> None:
    bar = ProgressBar(100, disable=True)
    bar(10, {"train/episode_reward": math.nan, "eval/success_rate": 0.5})
    assert bar._post == {"eval/success_rate": "0.5"}
    bar(20, {"train/episode_reward": -1.25})
    bar(30, {"train/episode_reward": math.nan})  # no episode ended since: the last value stays
    assert bar._post["episode_reward"] == "-1.25" and "nan" not in str(bar._post)
    bar.close()


# ---- faults: non-finite training, damaged checkpoints ----


@dataclasses.dataclass(frozen=True, eq=False)
class _Diverging(_Counter):
    """``_Counter`` whose head bias becomes NaN from iteration ``nan_at`` on (or, with ``loss_only``, whose
    reported loss does while the params stay finite)."""

    nan_at: int = 9
    loss_only: bool = False

    def _iteration(self, ts: _State) -> tuple[_State, dict[str, jax.Array], jax.Array]:
        ts, m, w = super()._iteration(ts)
        bad = ts.iteration >= self.nan_at
        m = {**m, "loss": jnp.where(bad, jnp.nan, 0.0)}
        if not self.loss_only:
            params = jax.tree_util.tree_map_with_path(
                lambda p, x: jnp.where(bad, jnp.nan, x) if "head" in jax.tree_util.keystr(p) else x, ts.params
            )
            ts = ts.replace(params=params)
        return ts, m, w


def _train_diverging(run_dir: str, **kw: Any) -> tuple[list[tuple[int, dict[str, float]]], str]:
    calls: list[tuple[int, dict[str, float]]] = []
    run = dataclasses.replace(RUN, checkpoints_to_keep=2)
    learner = _Diverging(BanditEnv(), run.num_envs, example_obs=np.zeros(2, np.float32), **kw)
    with pytest.raises(guard.NonFiniteError) as exc:
        loop.train(learner, run, run_dir=run_dir, progress_fn=lambda s, m: calls.append((s, m)))
    assert exc.value.env_steps == 80 and exc.value.last_checkpoint == 64
    return calls, str(exc.value)


def test_a_non_finite_state_stops_the_run_and_saves_nothing(tmp_path: Any) -> None:
    """NaN params from iteration 9 (env step 72): the chunk ending at 80 is reported and the run stops there;
    the checkpoints at 32 and 64 stay (none of the NaN state: it cannot rotate them out), no policy.npz."""
    run_dir = str(tmp_path / "run")
    calls, msg = _train_diverging(run_dir)
    assert "env step 80: non-finite train/loss = nan, params/params/head/bias" in msg
    assert "the newest checkpoint, step 64, is the last finite state" in msg
    assert [s for s, _ in calls] == [16, 32, 48, 64, 80] and math.isnan(calls[-1][1]["train/loss"])
    assert _checkpoints(run_dir) == [32, 64] and not os.path.exists(os.path.join(run_dir, "policy.npz"))
    learner = _Counter(BanditEnv(), RUN.num_envs, example_obs=np.zeros(2, np.float32))
    restored = loop.restore_policy(learner, run_dir)[1]
    assert _bias(restored) == pytest.approx(8.0, abs=0.02)  # the finite state of step 64


def test_a_non_finite_loss_alone_stops_the_run(tmp_path: Any) -> None:
    run_dir = str(tmp_path / "run")
    msg = _train_diverging(run_dir, loss_only=True)[1]
    assert "non-finite train/loss = nan." in msg  # the params are finite
    assert _checkpoints(run_dir) == [32, 64] and not os.path.exists(os.path.join(run_dir, "policy.npz"))


def test_resume_skips_a_damaged_checkpoint_for_the_newest_intact_one(
    tmp_path: Any, capsys: pytest.CaptureFixture
) -> None:
    """Checkpoint 96 truncated on disk: the resume says it skipped it and why, moves it to checkpoints.corrupt/,
    restores 64 and ends with the uninterrupted run's parameters; with every checkpoint damaged it stops with
    ``CheckpointError`` naming each."""
    run_dir = str(tmp_path / "run")
    _, params = _train(run_dir)
    corrupt_checkpoint(run_dir, 96)
    calls, again = _train(run_dir, resume=True)
    err = capsys.readouterr().err
    assert (
        "warning: skipped checkpoint 96" in err
        and "cannot be read" in err
        and "restored checkpoint 64" in err
    )
    assert [s for s, _ in calls] == [80, 96] and _bias(again) == _bias(params)
    assert _checkpoints(run_dir) == [32, 64, 96]
    assert os.listdir(os.path.join(run_dir, "checkpoints.corrupt")) == ["96"]
    # reading a run (export, evaluation) skips a damaged checkpoint too, but moves nothing
    corrupt_checkpoint(run_dir, 96)
    learner = _Counter(BanditEnv(), RUN.num_envs, example_obs=np.zeros(2, np.float32))
    assert _bias(loop.restore_policy(learner, run_dir)[1]) == pytest.approx(8.0, abs=0.02)
    assert _checkpoints(run_dir) == [32, 64, 96] and "skipped checkpoint 96" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match="checkpoint 96 in .* cannot be read"):
        loop.restore_policy(learner, run_dir, step=96)
    with pytest.raises(CheckpointError, match=r"no checkpoint 50 in .*; checkpoints: \[32, 64, 96\]"):
        loop.restore_policy(learner, run_dir, step=50)
    for step in (32, 64):
        corrupt_checkpoint(run_dir, step)
    with pytest.raises(CheckpointError, match="no checkpoint in .* can be read: 96: .*; 64: .*; 32: "):
        _train(run_dir, resume=True)
