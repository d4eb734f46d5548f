"""PPO's options beyond the paper's setup: reward normalisation, the linear learning-rate schedule, orthogonal
initialisation, an asymmetric critic on the privileged state, random-shift augmentation, the critic's value for
the calibration check and the training diagnostics; each against hand-computed numbers or a probe env."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics
from helpers import (
    PPO_BANDIT,
    PPO_BANDIT_LOOP,
    PPO_SMALL,
    TINY_CNN,
    assert_ppo_solves_bandit,
    leaves_equal,
    scale_head,
)

from mjxcath.algos import checkpoint, ppo
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, ValueNetwork, deterministic_action
from mjxcath.envs.probes import ImageProbeEnv, PointMassEnv
from mjxcath.numpy_policy import NumpyPolicy

# -------------------------------------------------------------------------------------------------------
# Reward normalisation


def test_reward_normalizer_against_the_running_std_by_hand() -> None:
    """Every step's scaled reward is r / sqrt(var + 1e-8), var the variance of all discounted returns so far
    pooled with gym's prior (mean 0, var 1, weight 1e-4); the return restarts after each episode end."""
    rng = np.random.default_rng(0)
    T, E, gamma = 25, 3, 0.9
    rewards = rng.normal(0.5, 2.0, size=(T, E)).astype(np.float32)
    done = (rng.uniform(size=(T, E)) < 0.2).astype(np.float32)
    state = ppo.init_reward_norm(E)
    step = jax.jit(lambda s, r, d: ppo.update_reward_norm(s, r, d, gamma))
    seen: list[float] = []
    acc = np.zeros(E)
    for t in range(T):
        acc = gamma * acc + rewards[t]  # the discounted return of each env's running episode
        seen.extend(acc)
        g = np.asarray(seen, np.float64)
        c0 = 1e-4
        mean = g.sum() / (len(g) + c0)
        var = (c0 * (1.0 + mean**2) + np.square(g - mean).sum()) / (len(g) + c0)
        state, scaled = step(state, jnp.asarray(rewards[t]), jnp.asarray(done[t]))
        np.testing.assert_allclose(np.asarray(scaled), rewards[t] / np.sqrt(var + 1e-8), rtol=2e-5)
        np.testing.assert_allclose(float(ppo.reward_std(state)), np.sqrt(var + 1e-8), rtol=2e-5)
        np.testing.assert_allclose(float(state.mean), mean, rtol=1e-4, atol=1e-5)
        acc = acc * (1.0 - done[t])
        np.testing.assert_allclose(np.asarray(state.returns), acc, rtol=1e-5, atol=1e-5)
    assert float(state.count) == pytest.approx(T * E + 1e-4)


def test_reward_normalization_in_the_rollout_and_value_in_reward_units() -> None:
    """The rollout's rewards are the env's divided by the normaliser's std (times reward_scaling), and
    ``Learner.value`` multiplies the value network back into env-reward units."""
    env = PointMassEnv(episode_length=5)
    cfg = dataclasses.replace(PPO_SMALL, reward_normalization=True, reward_scaling=0.5, unroll_length=6)
    learner = ppo.Learner.create(env, cfg, num_envs=4)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    assert ts.reward_norm is not None and ts.reward_norm.returns.shape == (4,)
    ts2, data = jax.jit(learner.rollout)(ts, jax.random.PRNGKey(1))
    # replay the rollout's env steps through the normaliser
    state = ppo.init_reward_norm(4)
    s, k = ts.env_state, jax.random.split(jax.random.PRNGKey(1), cfg.unroll_length)
    dist = learner.nets.parametric_action_distribution
    for t in range(cfg.unroll_length):
        logits = learner.nets.policy_network.apply(ts.normalizer, ts.params.policy, s.obs)
        s = jax.vmap(env.step)(s, dist.postprocess(dist.sample_no_postprocessing(logits, k[t])))
        state, scaled = ppo.update_reward_norm(state, s.reward, s.done, cfg.discounting)
        np.testing.assert_allclose(np.asarray(data.reward[t]), 0.5 * np.asarray(scaled), rtol=1e-5)
    assert data.reward.shape == (cfg.unroll_length, 4)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(ts2.reward_norm), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6)  # the jitted scan and this replay, to float32 rounding
    obs = ts2.env_state.obs
    v = learner.nets.value_network.apply(ts2.normalizer, ts2.params.value, obs)
    np.testing.assert_allclose(
        np.asarray(learner.value(ts2, obs)), np.asarray(v) * float(ppo.reward_std(state)) / 0.5, rtol=1e-6
    )
    assert learner.discount == cfg.discounting
    # without normalisation only reward_scaling is undone
    plain = ppo.Learner.create(env, PPO_SMALL, num_envs=4)
    ts_plain = jax.jit(plain.init)(jax.random.PRNGKey(0))
    assert ts_plain.reward_norm is None
    np.testing.assert_allclose(
        np.asarray(plain.value(ts_plain, obs)),
        np.asarray(plain.nets.value_network.apply(ts_plain.normalizer, ts_plain.params.value, obs)),
    )


# -------------------------------------------------------------------------------------------------------
# Learning-rate schedule


def test_linear_lr_schedule_values_and_the_optimiser_follows_it() -> None:
    cfg = dataclasses.replace(PPO_SMALL, learning_rate=1e-3, lr_schedule="linear")  # 4 updates per iteration
    per = cfg.updates_per_iteration
    assert per == 4
    schedule = ppo.make_lr_schedule(cfg, num_iterations=4)
    counts = [0, per - 1, per, 3 * per + 1, 4 * per, 9 * per]
    got = [float(schedule(jnp.int32(c))) for c in counts]
    np.testing.assert_allclose(got, [1e-3, 1e-3, 7.5e-4, 2.5e-4, 0.0, 0.0], rtol=1e-6, atol=1e-12)
    const = ppo.make_lr_schedule(PPO_SMALL, None)
    assert float(const(jnp.int32(1000))) == pytest.approx(PPO_SMALL.learning_rate)
    with pytest.raises(ValueError, match="total_steps"):
        ppo.Learner.create(PointMassEnv(), cfg, num_envs=16)
    # 16 envs * 4 steps = 64 per iteration: 200 steps -> 4 iterations
    learner = ppo.Learner.create(PointMassEnv(), cfg, num_envs=16, total_steps=200)
    # Adam on a constant gradient moves each weight by exactly the learning rate (clipping does not matter)
    params = {"w": jnp.zeros((3,))}
    opt = learner.optimizer
    opt_state = opt.init(params)
    grads = {"w": jnp.ones((3,))}
    steps = []
    for _ in range(5 * per):
        updates, opt_state = opt.update(grads, opt_state, params)
        steps.append(-float(updates["w"][0]))
    want = [1e-3 * max(0.0, 1.0 - (i // per) / 4) for i in range(5 * per)]
    np.testing.assert_allclose(steps, want, rtol=1e-4, atol=1e-12)
    with pytest.raises(ValueError, match="lr_schedule"):
        ppo.PPOConfig(lr_schedule="cosine")  # type: ignore[arg-type]


# -------------------------------------------------------------------------------------------------------
# Orthogonal initialisation


def _gram(w: jax.Array) -> np.ndarray:
    w = np.asarray(w).reshape((-1, w.shape[-1]))
    return w.T @ w


def test_orthogonal_init_statistics() -> None:
    """cleanrl's initialisation: W^T W = 2 I for the hidden (and conv) kernels, gain^2 I for the heads
    (policy 0.01, value 1.0), zero biases; the policy's std bias still gives init_noise_std."""
    orth = NetworkConfig(init="orthogonal", hidden=(32, 32), state_hidden=(32,), head_init_scale=0.01)
    cfg = dataclasses.replace(
        PPO_SMALL,
        init_noise_std=0.5,
        policy_network=orth,
        value_network=dataclasses.replace(orth, head_init_scale=1.0),
    )
    nets = ppo.make_networks((32,), 4, cfg, jnp.zeros((32,)))
    pol = nets.policy_network.init(jax.random.PRNGKey(0))["params"]
    val = nets.value_network.init(jax.random.PRNGKey(1))["params"]
    eye = np.eye(32)
    for layer in (pol["encoder"]["mlp_obs"]["dense_0"], pol["torso"]["dense_0"], pol["torso"]["dense_1"]):
        np.testing.assert_allclose(_gram(layer["kernel"]), 2.0 * eye, atol=1e-5)
        assert not np.any(np.asarray(layer["bias"]))
    np.testing.assert_allclose(_gram(pol["head"]["kernel"]), 1e-4 * np.eye(8), atol=1e-9)
    np.testing.assert_allclose(_gram(val["head"]["kernel"]), [[1.0]], atol=1e-5)
    np.testing.assert_allclose(_gram(val["torso"]["dense_1"]["kernel"]), 2.0 * eye, atol=1e-5)
    std = jax.nn.softplus(pol["head"]["bias"][4:]) + 1e-3
    np.testing.assert_allclose(np.asarray(std), 0.5, rtol=1e-5)
    assert not np.any(np.asarray(pol["head"]["bias"][:4]))
    # conv kernels (flattened to (k * k * C_in, C_out)) too
    cnn = dataclasses.replace(TINY_CNN, init="orthogonal", cnn_channels=(8, 16))
    conv = PolicyNetwork(cnn, 2).init(jax.random.PRNGKey(2), jnp.zeros((1, 12, 12, 1), jnp.uint8))["params"]
    for i, c in enumerate((8, 16)):
        np.testing.assert_allclose(
            _gram(conv["encoder"]["cnn_obs"][f"conv_{i}"]["kernel"]), 2 * np.eye(c), atol=1e-5
        )
    # the default is flax's lecun-normal: kernel variance 1 / fan_in, not orthogonal
    lecun = ValueNetwork(NetworkConfig(hidden=(256,))).init(jax.random.PRNGKey(3), jnp.zeros((1, 256)))
    w = np.asarray(lecun["params"]["torso"]["dense_0"]["kernel"])
    assert w.var() == pytest.approx(1 / 256, rel=0.05) and np.abs(_gram(w) - np.eye(256)).max() > 0.1
    with pytest.raises(ValueError, match="init"):
        NetworkConfig(init="xavier")  # type: ignore[arg-type]


# -------------------------------------------------------------------------------------------------------
# Asymmetric actor-critic: policy on pixels + proprioception, value on the privileged state


class ProprioImageProbe(ImageProbeEnv):
    """``ImageProbeEnv`` with the navigation env's ``obs_type="both", proprio=True`` layout:
    ``{"pixels": dot image, "proprio": affine(position) (2,), "state": (position, goal, 1) (5,)}``."""

    def _obs(self, pos: jax.Array, goal: jax.Array) -> Any:
        img = self.render_from_state(pos.astype(jnp.float16))
        proprio = pos * jnp.array([3.0, -2.0]) + jnp.array([5.0, 1.0])  # off-centre, so normalising matters
        return {"pixels": img, "proprio": proprio, "state": jnp.concatenate([pos, goal, jnp.ones((1,))])}

    @property
    def observation_shape(self) -> dict[str, tuple[int, ...]]:
        return {"pixels": (self.size, self.size, 1), "proprio": (2,), "state": (5,)}


@pytest.mark.slow
def test_asymmetric_value_on_privileged_state_end_to_end(tmp_path: Any) -> None:
    """Policy on ("pixels", "proprio"), value on ("state",) through train(): each network has only its inputs'
    parameters, both float leaves are normalised, the exported policy needs no state and matches the JAX policy
    with its normaliser, and the critic's value feeds the calibration metrics."""
    env = ProprioImageProbe(size=12, episode_length=5)
    cfg = dataclasses.replace(
        PPO_SMALL,
        policy_network=dataclasses.replace(TINY_CNN, obs_keys=("pixels", "proprio")),
        value_network=NetworkConfig(hidden=(32,), obs_keys=("state",)),
        reward_normalization=True,
    )
    run = LoopConfig(
        total_steps=16 * 4 * 2,
        num_envs=16,
        eval_every=0,
        eval_episodes=4,
        eval_max_steps=10,
        checkpoint_every=0,
    )
    folded, metrics = ppo.train(env, cfg, run, run_dir=str(tmp_path))
    for k in ("eval/value_reset", "eval/critic_calibration", "eval/discounted_return"):
        assert np.isfinite(metrics[k]), (k, metrics)
    learner = ppo.Learner.create(env, cfg, run.num_envs, run.total_steps)
    ts = ppo.restore_train_state(str(tmp_path), jax.jit(learner.init)(jax.random.PRNGKey(0)))
    pol, val = ts.params.policy["params"], ts.params.value["params"]
    assert pol["torso"]["dense_0"]["kernel"].shape[0] == TINY_CNN.cnn_dense + 2  # image features + proprio
    assert val["torso"]["dense_0"]["kernel"].shape[0] == 5 and "encoder" not in val  # the state only
    assert sorted(ts.normalizer.mean) == ["proprio", "state"]
    np.testing.assert_allclose(np.asarray(ts.normalizer.mean["state"][-1]), 1.0, rtol=1e-6)
    assert abs(float(ts.normalizer.mean["proprio"][0]) - 5.0) < 1.0
    obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(5), 32)).obs
    # the policy ignores the state, the value ignores the pixels and proprioception
    other = {**obs, "state": obs["state"] + 3.0}
    logits = learner.nets.policy_network.apply(ts.normalizer, ts.params.policy, obs)
    np.testing.assert_array_equal(
        logits, learner.nets.policy_network.apply(ts.normalizer, ts.params.policy, other)
    )
    other = {**obs, "pixels": 255 - obs["pixels"], "proprio": obs["proprio"] * 0.0}
    np.testing.assert_array_equal(learner.value(ts, obs), learner.value(ts, other))
    # policy.npz: only the policy's keys, the normaliser folded in, equal to the JAX policy
    policy = NumpyPolicy(str(tmp_path / "policy.npz"))
    assert sorted(policy.obs_spec) == ["pixels", "proprio"]
    want = np.asarray(ppo.deterministic_action(learner.nets, ts.normalizer, ts.params.policy, obs))
    no_state = {k: np.asarray(v) for k, v in obs.items() if k != "state"}
    np.testing.assert_allclose(policy(no_state), want, atol=1e-5)
    out = PolicyNetwork(cfg.policy_network, 4).apply(folded, obs)
    np.testing.assert_allclose(deterministic_action(out, 2), want, atol=1e-5)
    # with a larger head, so the comparison is not near zero
    params = ppo.PPOPolicyParams(ts.normalizer, scale_head(ts.params.policy, 30.0), None)
    want = np.asarray(ppo.deterministic_action(learner.nets, params.normalizer, params.policy, obs))
    got = PolicyNetwork(cfg.policy_network, 4).apply(
        ppo.deterministic_policy_params(cfg, params, learner.example_obs), no_state
    )
    assert np.std(want) > 0.05
    np.testing.assert_allclose(deterministic_action(got, 2), want, atol=1e-5)


@pytest.mark.parametrize(
    "net",
    [
        NetworkConfig(hidden=(16,)),
        NetworkConfig(hidden=(16,), state_hidden=(6,)),
        NetworkConfig(hidden=()),
        NetworkConfig(hidden=(16,), obs_keys=("pixels", "proprio")),
        NetworkConfig(hidden=(16,), state_hidden=(6,), obs_keys=("proprio", "state")),
    ],
    ids=["torso", "state_mlp", "head", "keys_pixels_proprio", "keys_floats"],
)
def test_fold_normalizer_every_float_leaf_the_policy_reads(net: NetworkConfig) -> None:
    """On raw observations the folded params equal the original ones on normalised observations."""
    net = dataclasses.replace(net, cnn_channels=(4,), cnn_kernels=(3,), cnn_strides=(2,), cnn_dense=8)
    key = jax.random.PRNGKey(0)
    k1, k2, k3, k4 = jax.random.split(key, 4)
    obs = {
        "pixels": jax.random.randint(k1, (20, 9, 9, 1), 0, 255).astype(jnp.uint8),
        "proprio": jax.random.normal(k2, (20, 3)) * 4.0 + 2.0,
        "state": jax.random.normal(k3, (20, 5)) * jnp.arange(1.0, 6.0) - 3.0,
    }
    example = jax.tree.map(lambda x: x[0], obs)
    normalizer = running_statistics.update(ppo.init_normalizer(example), ppo.float_part(obs))
    module = PolicyNetwork(net, 4)
    params = module.init(k4, ppo.select_keys(obs, net.obs_keys))
    params = jax.tree.map(lambda x: x + 0.3 * jax.random.normal(k4, x.shape), params)
    want = module.apply(params, ppo.normalize_obs(ppo.select_keys(obs, net.obs_keys), normalizer))
    folded = ppo.fold_normalizer(params, normalizer, net, example)
    got = module.apply(folded, obs)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-4)
    assert np.std(np.asarray(want)) > 0.1


# -------------------------------------------------------------------------------------------------------
# Augmentation and diagnostics


@pytest.mark.slow
def test_augment_shift_changes_the_update_not_the_rollout() -> None:
    env = ImageProbeEnv(size=12, obs_type="pixels", episode_length=5)
    base = dataclasses.replace(PPO_SMALL, policy_network=TINY_CNN, value_network=TINY_CNN)
    results = {}
    for shift in (0, 2):
        learner = ppo.Learner.create(env, dataclasses.replace(base, augment_shift=shift), num_envs=8)
        ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
        results[shift] = jax.jit(learner.train_iteration)(ts)[:2]
    (ts0, m0), (ts2, m2) = results[0], results[2]
    assert m0["reward_per_step"] == m2["reward_per_step"] and m0["value_mean"] == m2["value_mean"]
    assert leaves_equal(ts0.env_state.obs, ts2.env_state.obs)
    assert not leaves_equal(ts0.params, ts2.params)
    with pytest.raises(ValueError, match="augment_shift"):
        ppo.PPOConfig(augment_shift=-1)


def test_training_diagnostics() -> None:
    """Fraction of clipped gradients, approximate KL, clip fraction, explained variance, policy std and the
    learning rate are reported; the clipped fraction is 1 under a tiny max_grad_norm and 0 without clipping."""
    env = PointMassEnv(episode_length=5)
    got = {}
    for clip in (1e-8, 0.0):
        learner = ppo.Learner.create(env, dataclasses.replace(PPO_SMALL, max_grad_norm=clip), num_envs=8)
        ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
        got[clip] = jax.jit(learner.train_iteration)(ts)[1]
    m = got[1e-8]
    for k in ("grad_clipped", "grad_norm", "approx_kl", "clip_fraction", "explained_variance", "policy_std"):
        assert k in m and np.isfinite(float(m[k])), k
    assert float(m["grad_clipped"]) == 1.0 and float(got[0.0]["grad_clipped"]) == 0.0
    assert float(m["learning_rate"]) == pytest.approx(PPO_SMALL.learning_rate)
    assert float(m["policy_std"]) == pytest.approx(PPO_SMALL.init_noise_std, rel=0.05)
    assert float(m["approx_kl"]) >= -1e-6 and 0.0 <= float(m["clip_fraction"]) <= 1.0
    v = jnp.array([1.0, 2.0, 3.0, 4.0])
    assert float(ppo.explained_variance(v, v)) == 1.0
    assert float(ppo.explained_variance(jnp.full(4, 2.5), v)) == pytest.approx(0.0)
    assert float(ppo.explained_variance(v, jnp.ones(4))) == 0.0  # returns that do not vary


def test_value_warmup_keeps_the_policy_until_its_env_steps() -> None:
    """With ``value_warmup_steps`` the first iterations change the value network and not the policy (the
    surrogate and entropy terms weighted 0); from the iteration that starts at or after it both learn."""
    env = PointMassEnv(episode_length=5)
    per_iteration = 8 * PPO_SMALL.unroll_length  # 32 env steps
    cfg = dataclasses.replace(PPO_SMALL, value_warmup_steps=2 * per_iteration)
    learner = ppo.Learner.create(env, cfg, num_envs=8)
    step = jax.jit(learner.train_iteration)
    ts0 = jax.jit(learner.init)(jax.random.PRNGKey(0))
    ts1, m1, _ = step(ts0)
    ts2, m2, _ = step(ts1)
    ts3, m3, _ = step(ts2)  # starts at 64 env steps: the policy learns
    assert leaves_equal(ts0.params.policy, ts2.params.policy)
    assert not leaves_equal(ts0.params.value, ts1.params.value)
    assert not leaves_equal(ts2.params.policy, ts3.params.policy)
    assert [float(m["policy_weight"]) for m in (m1, m2, m3)] == [0.0, 0.0, 1.0]
    with pytest.raises(ValueError, match="value_warmup_steps"):
        ppo.PPOConfig(value_warmup_steps=-1)


# -------------------------------------------------------------------------------------------------------
# Learning and resume with the options on


BANDIT = dataclasses.replace(
    PPO_BANDIT,
    reward_normalization=True,
    lr_schedule="linear",
    augment_shift=2,  # float observations: a no-op
    policy_network=NetworkConfig(hidden=(64, 64), init="orthogonal"),
    value_network=NetworkConfig(hidden=(64, 64), init="orthogonal", head_init_scale=1.0),
)
BANDIT_LOOP = dataclasses.replace(PPO_BANDIT_LOOP, log_every=64 * 8 * 10, eval_episodes=64)


@pytest.mark.slow
def test_ppo_with_the_options_solves_bandit_probe() -> None:
    metrics = assert_ppo_solves_bandit(BANDIT, BANDIT_LOOP)
    assert metrics["train/learning_rate"] < BANDIT.learning_rate / 2  # decayed
    # the critic's value at the reset states, in env-reward units (every reward is <= 0). It lags the improving
    # policy here (measured: -0.08 against returns of -0.01; without the options -0.01 to -0.03 against -0.005),
    # so only its sign and size are checked; its scaling is checked exactly in
    # test_reward_normalization_in_the_rollout_and_value_in_reward_units.
    assert -0.5 < metrics["eval/value_reset"] < 0.0 and np.isfinite(metrics["eval/critic_calibration"]), (
        metrics
    )


@pytest.mark.slow
def test_resume_is_exact_with_the_options(tmp_path: Any) -> None:
    """A run stopped after a checkpoint and resumed ends with the uninterrupted run's training state
    (reward normaliser, linear schedule, augmentation, orthogonal init and an asymmetric critic included)."""
    env = ImageProbeEnv(size=12, obs_type="dict", episode_length=5)
    cfg = dataclasses.replace(
        PPO_SMALL,
        reward_normalization=True,
        lr_schedule="linear",
        augment_shift=1,
        policy_network=dataclasses.replace(TINY_CNN, init="orthogonal"),
        value_network=dataclasses.replace(
            TINY_CNN, init="orthogonal", head_init_scale=1.0, obs_keys=("state",)
        ),
    )
    batch = 8 * 4
    run = LoopConfig(
        total_steps=batch * 4,
        num_envs=8,
        log_every=batch,
        eval_every=0,
        eval_episodes=0,
        checkpoint_every=batch * 2,
        mesh_always=True,  # the data-parallel path: the normaliser's per-env returns are env-sharded
    )
    ppo.train(env, cfg, run, run_dir=str(tmp_path / "full"))

    class Stop(Exception):
        pass

    def stop_after_checkpoint(step: int, _: dict[str, float]) -> None:
        if step > run.checkpoint_every:
            raise Stop

    with pytest.raises(Stop):
        ppo.train(env, cfg, run, run_dir=str(tmp_path / "cut"), progress_fn=stop_after_checkpoint)
    assert checkpoint.latest_checkpoint(str(tmp_path / "cut")) == run.checkpoint_every
    ppo.train(env, cfg, run, run_dir=str(tmp_path / "cut"), resume=True)
    learner = ppo.Learner.create(env, cfg, run.num_envs, run.total_steps)
    target = jax.jit(learner.init)(jax.random.PRNGKey(0))
    full = ppo.restore_train_state(str(tmp_path / "full"), target)
    cut = ppo.restore_train_state(str(tmp_path / "cut"), target)
    assert int(full.iteration) == 4 and float(full.reward_norm.count) > 1.0
    assert leaves_equal(full, cut)
