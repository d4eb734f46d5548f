"""DDPG's TD3-style and pixel options: random-shift augmentation, the clipped double-Q target with target
smoothing, delayed actor updates, LayerNorm and observation keys (asymmetric actor-critic), the noise schedule and
the critic-calibration diagnostic; each against hand-computed numbers or a probe env."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ddpg_bandit_error, ddpg_probe_configs

from mjxcath.algos import augment
from mjxcath.algos.ddpg import Learner, train
from mjxcath.algos.ddpg.losses import target_value
from mjxcath.algos.export import export_policy
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork
from mjxcath.envs.probes import BanditEnv
from mjxcath.numpy_policy import NumpyPolicy


def test_random_shift_is_a_crop_of_the_edge_padded_image():
    img = jnp.arange(2 * 5 * 6 * 1, dtype=jnp.uint8).reshape(2, 5, 6, 1)
    pad = 2
    out = np.asarray(augment.random_shift(img, jax.random.PRNGKey(0), pad))
    assert out.shape == img.shape and out.dtype == np.uint8
    padded = np.pad(np.asarray(img), ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    for b in range(2):
        crops = [padded[b, i : i + 5, j : j + 6] for i in range(2 * pad + 1) for j in range(2 * pad + 1)]
        assert any(np.array_equal(out[b], c) for c in crops)
    shifted = [np.asarray(augment.random_shift(img, jax.random.PRNGKey(k), pad)) for k in range(8)]
    assert len({s.tobytes() for s in shifted}) > 1  # the offset is random
    # float leaves pass through, image leaves of a dict are shifted
    obs = {"pixels": img, "proprio": jnp.ones((2, 3))}
    got = augment.shift_observations(obs, jax.random.PRNGKey(1), pad)
    np.testing.assert_array_equal(np.asarray(got["proprio"]), 1.0)
    assert augment.shift_observations(obs, jax.random.PRNGKey(1), 0) is obs


def test_td3_target_by_hand():
    q = lambda a: jnp.stack([a.sum(-1), 2.0 * a.sum(-1)], -1)  # noqa: E731  two heads
    a = jnp.array([[0.5, 0.25], [-0.5, -0.25]])
    np.testing.assert_allclose(np.asarray(target_value(q, a, jax.random.PRNGKey(0))), [0.75, -1.5])
    # smoothing: the noisy action stays within the clip and in [-1, 1]
    big = target_value(lambda a: a, jnp.full((1000, 1), 0.9), jax.random.PRNGKey(1), 5.0, 0.3)
    assert float(big.min()) >= 0.6 - 1e-6 and float(big.max()) <= 1.0


@pytest.mark.slow
def test_td3_options_solve_the_bandit():
    """Twin critics, target smoothing, a delayed actor, LayerNorm and a noise schedule together still reach the
    bandit's known optimum a*(c) = 0.5 c + (0.3, -0.2)."""
    env = BanditEnv()
    ln = NetworkConfig(hidden=(64, 64), layer_norm=True)
    cfg, run = ddpg_probe_configs(
        twin_critics=True,
        target_noise=0.1,
        actor_delay=2,
        actor_network=ln,
        critic_network=ln,
        noise_std_final=0.05,
        noise_decay_steps=4000,
    )
    params, metrics = train(env, cfg, run)
    err = ddpg_bandit_error(env, cfg, run, params)
    assert err < 0.15, err
    # gamma = 0: the value of the policy at a reset state is its one-step reward (critic calibration)
    assert abs(metrics["eval/value_reset"] - metrics["eval/discounted_return"]) < 0.05, metrics
    assert metrics["eval/discounted_return"] == pytest.approx(metrics["eval/episode_reward"], rel=1e-5)


@pytest.mark.slow
def test_actor_updates_every_actor_delay_steps_and_noise_schedule():
    env = BanditEnv()
    cfg, run = ddpg_probe_configs(
        actor_delay=3, twin_critics=True, noise_std_final=0.1, noise_decay_steps=100
    )
    learner = Learner.create(env, cfg, run.num_envs)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    ts = jax.jit(learner.collect)(ts, jax.random.PRNGKey(1))[0]
    from mjxcath.algos import replay

    _, traj = jax.jit(learner.collect)(ts, jax.random.PRNGKey(2))
    ts = ts.replace(buffer=replay.replay_insert(ts.buffer, traj))
    ts = ts.replace(buffer=replay.replay_insert(ts.buffer, traj))
    update = jax.jit(learner.update)
    changed = []
    for k in range(6):
        before = ts.actor_params
        ts, m = update(ts, jax.random.PRNGKey(10 + k))
        diff = jax.tree.leaves(jax.tree.map(lambda a, b: jnp.abs(a - b).max(), before, ts.actor_params))
        changed.append(max(float(d) for d in diff) > 0)
        assert float(m["actor_updates"]) == float(changed[-1])
    assert changed == [False, False, True, False, False, True]  # updates 3 and 6
    sched = [float(learner.noise_schedule(jnp.int32(s))) for s in (0, 50, 100, 1000)]
    np.testing.assert_allclose(sched, [1.0, (1 + 1 / 3) / 2, 1 / 3, 1 / 3], rtol=1e-6)


def test_layer_norm_and_obs_keys_export_to_numpy(tmp_path):
    """A LayerNorm actor reading only the image and proprioception of a dict observation: the NumPy runtime
    computes the same actions from the full observation."""
    net = NetworkConfig(
        cnn_channels=(4,),
        cnn_kernels=(4,),
        cnn_strides=(2,),
        cnn_dense=16,
        hidden=(8,),
        layer_norm=True,
        state_hidden=(6,),
        obs_keys=("pixels", "proprio"),
    )
    module = PolicyNetwork(net, 2)
    key = jax.random.PRNGKey(0)
    obs = {
        "pixels": jax.random.randint(key, (3, 12, 12, 1), 0, 255).astype(jnp.uint8),
        "proprio": jax.random.normal(key, (3, 5)),
        "state": jax.random.normal(key, (3, 7)),  # the critic's, not read by this actor
    }
    params = module.init(key, obs)
    params = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(key, x.shape), params)
    assert "ln_0" in params["params"]["torso"] and "cnn_state" not in str(jax.tree.structure(params))
    path = export_policy(str(tmp_path / "p.npz"), net, params, 2, jax.tree.map(lambda x: x[0], obs))
    ours = NumpyPolicy(path)(jax.tree.map(np.asarray, obs))
    want = np.tanh(np.asarray(module.apply(params, obs)))
    np.testing.assert_allclose(ours, want, atol=1e-5)
    assert sorted(ours_spec := NumpyPolicy(path).obs_spec) == ["pixels", "proprio"], ours_spec
