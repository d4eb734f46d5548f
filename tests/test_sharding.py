"""Data-parallel training (``mjxcath.algos.sharding``): DDPG and PPO on 4 forced host devices end with the same
parameters as on 1 device (same global batch and seed), a checkpoint written with 4 devices restores with 1, and
the data-parallel path on a 1-device mesh (``mesh_always``) matches the plain one.

The device count is fixed when jax starts (``--xla_force_host_platform_device_count``), so each part runs in a
subprocess with its own ``XLA_FLAGS``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mjxcath.algos.config import LoopConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

COMMON = textwrap.dedent(
    """
    import sys
    import jax
    import numpy as np
    from mjxcath.algos import ddpg, ppo, sharding
    from mjxcath.algos.config import LoopConfig
    from mjxcath.algos.networks import NetworkConfig
    from mjxcath.envs.probes import BanditEnv, PointMassEnv

    SMALL = NetworkConfig(hidden=(16, 16))
    OUT = sys.argv[1]

    DDPG = ddpg.DDPGConfig(
        unroll_length=2, batch_size=32, replay_size=96, warmup_steps=16, learning_starts=16,
        updates_per_iteration=2, actor_network=SMALL, critic_network=SMALL, noise_type="ou", n_step=2,
    )
    PPO = ppo.PPOConfig(
        unroll_length=4, num_minibatches=2, num_epochs=2, policy_network=SMALL, value_network=SMALL
    )

    def loop_config(total_steps, num_devices, checkpoint_every=0, mesh_always=False):
        return LoopConfig(
            num_envs=8, num_devices=num_devices, total_steps=total_steps, log_every=16, eval_every=0,
            eval_episodes=4, eval_max_steps=4, checkpoint_every=checkpoint_every, mesh_always=mesh_always,
        )

    def flat(params):
        return np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree.leaves(params)])
    """
)

# 4 devices: 1-device vs 4-device runs (the latter checkpointed midway), sharded placement.
WRITE = COMMON + textwrap.dedent(
    """
    assert jax.local_device_count() == 4, jax.devices()
    env_d, env_p = BanditEnv(), PointMassEnv(episode_length=6)
    # the placement splits the env axis (axis 1 of the replay) and replicates the rest
    learner = ddpg.Learner.create(env_d, DDPG, 8)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    shardings = sharding.train_state_shardings(ts, sharding.make_mesh(4), 8, ddpg.DATA_PARALLEL_AXES)
    placed = sharding.place(ts, shardings)
    obs, row = placed.env_state.obs, jax.tree.leaves(placed.buffer.data)[0]
    assert len(obs.sharding.device_set) == 4 and obs.addressable_shards[0].data.shape[0] == 2
    assert row.addressable_shards[0].data.shape[1] == 2 and row.shape[1] == 8
    kernel = jax.tree.leaves(placed.actor_params)[0]
    assert kernel.sharding.is_fully_replicated and len(kernel.sharding.device_set) == 4
    init = flat(learner.policy_params(ts))
    out = {"ddpg_init": init}
    for name, algo, env, cfg in (("ddpg", ddpg, env_d, DDPG), ("ppo", ppo, env_p, PPO)):
        params, _ = algo.train(env, cfg, loop_config(96, 1))
        out[f"{name}_1"] = flat(params)
        params, _ = algo.train(env, cfg, loop_config(96, 4, checkpoint_every=48), run_dir=f"{OUT}/{name}_run")
        out[f"{name}_4"] = flat(params)
    np.savez(f"{OUT}/params.npz", **out)
    """
)

# 1 device: drop the final 4-device checkpoint, resume the midway one and finish the run.
RESUME = COMMON + textwrap.dedent(
    """
    import os, shutil
    from mjxcath.algos.checkpoint import latest_checkpoint
    assert jax.local_device_count() == 1, jax.devices()
    out = {}
    for name, algo, env, cfg in (
        ("ddpg", ddpg, BanditEnv(), DDPG), ("ppo", ppo, PointMassEnv(episode_length=6), PPO)
    ):
        run_dir = f"{OUT}/{name}_run"
        assert latest_checkpoint(run_dir) == 96, latest_checkpoint(run_dir)
        shutil.rmtree(os.path.join(run_dir, "checkpoints", "96"))
        assert 0 < latest_checkpoint(run_dir) < 96
        _, policy, _ = algo.restore_policy(run_dir, env)  # a 4-device checkpoint, restored on 1 device
        out[f"{name}_policy"] = flat(policy)
        params, _ = algo.train(env, cfg, loop_config(96, 1, checkpoint_every=48), run_dir=run_dir, resume=True)
        out[f"{name}_resumed"] = flat(params)
        # the data-parallel code path on a 1-device mesh (what a single GPU can check of it)
        params, _ = algo.train(env, cfg, loop_config(96, 1, mesh_always=True))
        out[f"{name}_mesh1"] = flat(params)
    np.savez(f"{OUT}/resumed.npz", **out)
    """
)


def _run(script: str, out_dir: str, num_devices: int) -> None:
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "").replace("--xla_force_host_platform_device_count", "--_ignored")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={num_devices}".strip()
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", script, out_dir],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]


@pytest.mark.slow
def test_data_parallel_matches_single_device_and_checkpoints_reshard(tmp_path: object) -> None:
    out = str(tmp_path)
    _run(WRITE, out, 4)
    _run(RESUME, out, 1)
    p = np.load(os.path.join(out, "params.npz"))
    r = np.load(os.path.join(out, "resumed.npz"))
    assert np.abs(p["ddpg_1"] - p["ddpg_init"]).max() > 1e-3  # training changed the actor
    for name in ("ddpg", "ppo"):
        assert r[f"{name}_policy"].shape == p[f"{name}_1"].shape and np.isfinite(r[f"{name}_policy"]).all()
        np.testing.assert_allclose(p[f"{name}_4"], p[f"{name}_1"], rtol=1e-4, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(r[f"{name}_resumed"], p[f"{name}_1"], rtol=1e-4, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(r[f"{name}_mesh1"], p[f"{name}_1"], rtol=1e-4, atol=1e-5, err_msg=name)


def test_num_envs_must_divide_across_devices() -> None:
    with pytest.raises(ValueError, match="not divisible by num_devices"):
        LoopConfig(num_envs=6, num_devices=4)
    with pytest.raises(ValueError, match="num_devices must be >= 0"):
        LoopConfig(num_envs=8, num_devices=-1)
    assert (
        LoopConfig(num_envs=6, num_devices=0).num_devices == 0
    )  # resolved against the local devices in train
