"""The env benchmark (``mjxcath-bench``): ``mujoco.rollout``, its baseline, does the env's own work, from the
state the env's timed steps start from with the same actions, and every row is a median of alternating timings."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

import mjxcath
from mjxcath.algos.acting import batched_reset, batched_step
from mjxcath.bench.rollout import held_controls, start_of_env
from mjxcath.cli import bench


def test_rollout_from_the_envs_state_with_its_actions_ends_where_the_env_does() -> None:
    """MuJoCo C env (arch1, training preset, 2 envs): after 4 steps, ``start_of_env`` of the batch and 3 more of
    the env's actions in ``mujoco.rollout`` give the env's joint positions (float32 readout) after those steps."""
    env = mjxcath.make("navigate", phantom="arch1", obs_type="state", impl="c", num_envs=2)
    step = jax.jit(lambda s, a: batched_step(env, s, a))
    state = jax.jit(lambda k: batched_reset(env, k, 2))(jax.random.PRNGKey(3))
    rng = np.random.default_rng(0)
    for _ in range(4):
        state = step(state, jnp.asarray(rng.uniform(-1, 1, (2, 2)), jnp.float32))
    start, warm = start_of_env(env, state.data)
    actions = rng.uniform(-1, 1, (3, 2, 2)).astype(np.float32)
    for a in actions:
        state = step(state, jnp.asarray(a))
    m = env.mj_model
    datas = [mujoco.MjData(m) for _ in range(2)]
    ctrl = held_controls(np.swapaxes(actions, 0, 1), env.scene.physics.substeps)
    out, _ = mujoco.rollout.rollout(m, datas, start, ctrl, initial_warmstart=warm)
    d = mujoco.MjData(m)
    for i in range(2):
        mujoco.mj_setState(m, d, out[i, -1], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        np.testing.assert_allclose(np.asarray(state.data.qpos[i]), d.qpos, atol=1e-6, rtol=0)


def test_rows_are_medians_of_alternating_timings() -> None:
    rows = bench.run(bench.BenchArgs(impl="c", batch_sizes=(2,), steps=2, repeats=3))
    env_row, base = rows
    assert len(env_row["times_s"]) == 3 and len(base["times_s"]) == 3
    assert np.isclose(env_row["ms_per_batched_step"], 1e3 * np.median(env_row["times_s"]) / 2)
    assert np.isclose(env_row["ratio"], env_row["control_steps_per_s"] / base["control_steps_per_s"])
    assert base["start"] == "the env's state at the start of its timed steps"
