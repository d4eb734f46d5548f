"""PPO: GAE against a plain Python loop, learning on probe envs, determinism, exact resume, policy export."""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics
from brax.training.agents.ppo.networks import make_inference_fn
from helpers import (
    PPO_BANDIT,
    PPO_BANDIT_LOOP,
    PPO_SMALL,
    TINY_CNN,
    assert_ppo_solves_bandit,
    leaves_equal,
    ppo_policy_action,
    scale_head,
)

from mjxcath.algos import checkpoint, loop, ppo
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.export import export_policy
from mjxcath.envs.base import Env, State
from mjxcath.envs.probes import ImageProbeEnv, ProbeEnv
from mjxcath.numpy_policy import NumpyPolicy

# -------------------------------------------------------------------------------------------------------
# Tiny probe envs (known answers)


class PointProbe(ProbeEnv):
    """1-D point mass ``x' = x + 0.2 a``, reward ``-|x|``, time-out after ``horizon`` steps (truncation)."""

    ACTION_SIZE = 1

    def __init__(self, horizon: int = 8) -> None:
        self.horizon = horizon

    def _obs(self, x: jax.Array) -> jax.Array:
        return jnp.stack([x, jnp.zeros(())])

    def _start(self, rng: jax.Array) -> jax.Array:
        return jax.random.uniform(rng, (), minval=-1.0, maxval=1.0)

    def reset(self, rng: jax.Array) -> State:
        rng, k = jax.random.split(rng)
        x = self._start(k)
        zero = jnp.zeros(())
        info = {"rng": rng, "steps": zero, "truncation": zero, "terminated": zero, "x": x}
        info["final_obs"] = self._obs(x)
        return State(None, self._obs(x), zero, zero, {"abs_x": jnp.abs(x)}, info)

    def step(self, state: State, action: jax.Array) -> State:
        rng, k = jax.random.split(state.info["rng"])
        x = jnp.clip(state.info["x"] + 0.2 * action[0], -2.0, 2.0)
        steps = state.info["steps"] + 1.0
        trunc = (steps >= self.horizon).astype(jnp.float32)
        x0 = self._start(k)
        new_x = jnp.where(trunc > 0, x0, x)
        final_obs = self._obs(x)
        info = {
            "rng": rng,
            "steps": jnp.where(trunc > 0, 0.0, steps),
            "truncation": trunc,
            "terminated": jnp.zeros(()),
            "x": new_x,
            "final_obs": final_obs,
        }
        return State(None, self._obs(new_x), -jnp.abs(x), trunc, {"abs_x": jnp.abs(x)}, info)


# -------------------------------------------------------------------------------------------------------
# GAE


def gae_python(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    termination: np.ndarray,
    done: np.ndarray,
    discount: float,
    lam: float,
) -> np.ndarray:
    """Reference GAE, one env at a time, written from the definition with explicit episode boundaries."""
    T, B = rewards.shape
    adv = np.zeros((T, B))
    for b in range(B):
        for t in range(T):
            # sum over the rest of this episode inside the unroll
            total, weight = 0.0, 1.0
            for u in range(t, T):
                boot = 0.0 if termination[u, b] else discount * next_values[u, b]
                total += weight * (rewards[u, b] + boot - values[u, b])
                if done[u, b]:
                    break
                weight *= discount * lam
            adv[t, b] = total
    return adv


def test_gae_matches_python_loop_with_truncation_and_termination() -> None:
    rng = np.random.default_rng(0)
    T, B = 12, 5
    rewards = rng.normal(size=(T, B))
    values = rng.normal(size=(T, B))
    next_values = rng.normal(size=(T, B))
    done = (rng.uniform(size=(T, B)) < 0.25).astype(np.float64)
    # about half of the ended episodes are time-outs (bootstrap), half terminations (no bootstrap)
    termination = done * (rng.uniform(size=(T, B)) < 0.5)
    done[3, 0], termination[3, 0] = 1.0, 0.0  # surely one truncation
    done[5, 1], termination[5, 1] = 1.0, 1.0  # and one termination
    for discount, lam in [(0.99, 0.95), (0.9, 1.0), (0.8, 0.0)]:
        adv, ret = ppo.compute_gae(
            *(jnp.asarray(a, jnp.float32) for a in (rewards, values, next_values, termination, done)),
            discount=discount,
            lambda_=lam,
        )
        want = gae_python(rewards, values, next_values, termination, done, discount, lam)
        np.testing.assert_allclose(np.asarray(adv), want, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(ret), want + values, rtol=1e-5, atol=1e-5)
    # truncation bootstraps on next_values, termination does not
    adv, _ = ppo.compute_gae(
        *(jnp.asarray(a, jnp.float32) for a in (rewards, values, next_values, termination, done)),
        discount=0.9,
        lambda_=0.0,
    )
    assert np.isclose(adv[3, 0], rewards[3, 0] + 0.9 * next_values[3, 0] - values[3, 0], atol=1e-5)
    assert np.isclose(adv[5, 1], rewards[5, 1] - values[5, 1], atol=1e-5)


BATCH = 16 * 4  # num_envs * unroll_length: env steps per iteration
SMALL_LOOP = LoopConfig(
    total_steps=BATCH * 6,
    num_envs=16,
    log_every=BATCH,  # a report every iteration
    eval_every=BATCH * 2,
    eval_episodes=4,
    eval_max_steps=20,
    checkpoint_every=BATCH * 3,
)


def test_rollout_bootstraps_on_final_obs_value() -> None:
    """The value target of a time-out step is V(final_obs), not V(first obs of the next episode)."""
    env = PointProbe(horizon=3)
    config = dataclasses.replace(PPO_SMALL, unroll_length=7, num_minibatches=1)
    learner = ppo.Learner.create(env, config, num_envs=4)
    nets = learner.nets
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    _, data = jax.jit(learner.rollout)(ts, jax.random.PRNGKey(1))
    value_fn = jax.jit(lambda o: nets.value_network.apply(ts.normalizer, ts.params.value, o))
    assert float(data.done.sum()) == 2 * 4  # time-outs after steps 3 and 6
    assert float(data.termination.sum()) == 0.0
    np.testing.assert_allclose(data.value[1:], value_fn(data.obs[1:]), atol=1e-6)
    not_done = data.done[:-1] == 0
    np.testing.assert_allclose(data.next_value[:-1][not_done], data.value[1:][not_done], atol=1e-6)
    # at a time-out the next obs is a fresh episode; the target uses the ended episode's last obs
    d = np.asarray(data.done[:-1]) > 0
    assert np.abs(np.asarray(data.next_value[:-1])[d] - np.asarray(data.value[1:])[d]).max() > 1e-6


# -------------------------------------------------------------------------------------------------------
# Learning, determinism, resume


@pytest.mark.slow
def test_ppo_solves_bandit_probe() -> None:
    """The shared 1-step bandit probe: the deterministic policy gets close to the known optimum a*(c)."""
    # measured for seeds 0-2: RMS error 0.05-0.15, eval > -0.035
    assert_ppo_solves_bandit(PPO_BANDIT, PPO_BANDIT_LOOP)


@pytest.mark.slow
def test_deterministic_resume_and_progress(tmp_path: Any) -> None:
    """Same seed -> same params; a run stopped at a checkpoint and resumed ends with the uninterrupted run's
    params; progress_fn gets every iteration's train/* keys and eval/* keys at the eval steps."""
    env = PointProbe(horizon=5)
    calls: list[tuple[int, dict[str, float]]] = []
    full, m_full = ppo.train(
        env,
        PPO_SMALL,
        SMALL_LOOP,
        run_dir=str(tmp_path / "full"),
        progress_fn=lambda s, m: calls.append((s, m)),
    )
    again, m_again = ppo.train(env, PPO_SMALL, SMALL_LOOP)
    assert leaves_equal(full, again)
    assert m_full == pytest.approx(m_again, nan_ok=True)

    half = dataclasses.replace(SMALL_LOOP, total_steps=SMALL_LOOP.checkpoint_every)
    run = str(tmp_path / "resumed")
    ppo.train(env, PPO_SMALL, half, run_dir=run)
    assert checkpoint.latest_checkpoint(run) == SMALL_LOOP.checkpoint_every
    steps: list[int] = []
    resumed, _ = ppo.train(
        env, PPO_SMALL, SMALL_LOOP, run_dir=run, resume=True, progress_fn=lambda s, m: steps.append(s)
    )
    assert steps[0] == SMALL_LOOP.checkpoint_every + BATCH  # it did not start over
    assert leaves_equal(full, resumed)
    # the whole final training state (params, optimiser, normaliser, envs, rng) is the same
    learner = ppo.Learner.create(env, PPO_SMALL, SMALL_LOOP.num_envs)
    target = jax.jit(learner.init)(jax.random.PRNGKey(SMALL_LOOP.seed))
    iterations = loop.num_iterations(SMALL_LOOP.total_steps, BATCH)
    ts_full = ppo.restore_train_state(str(tmp_path / "full"), target, iterations * BATCH)
    ts_resumed = ppo.restore_train_state(run, target, iterations * BATCH)
    assert int(ts_full.iteration) == iterations
    assert leaves_equal(ts_full, ts_resumed)
    assert not leaves_equal(ts_full.params, target.params)
    cfg, restored, out_size = ppo.restore_policy(run, env)
    assert cfg == PPO_SMALL.policy_network and out_size == 2 and leaves_equal(restored, resumed)
    assert checkpoint.load_config(run, ppo.PPOConfig) == ("ppo", PPO_SMALL)
    assert checkpoint.load_loop_config(run) == SMALL_LOOP
    assert os.path.exists(os.path.join(run, "policy.npz"))

    assert [s for s, _ in calls] == [BATCH * (i + 1) for i in range(iterations)]
    for k in (
        "train/episode_reward",
        "train/episode_length",
        "train/policy_loss",
        "train/v_loss",
        "train/abs_x",
    ):
        assert k in calls[-1][1], k
    assert [s for s, m in calls if "eval/episode_reward" in m] == [128, 256, 384]
    assert calls[-1][1]["eval/episode_length"] == 5.0
    lengths = [m["train/episode_length"] for _, m in calls if m["train/episodes"] > 0]
    assert len(lengths) >= 4 and all(v == 5.0 for v in lengths)
    # a different seed gives different initial parameters
    ts1 = jax.jit(learner.init)(jax.random.PRNGKey(1))
    assert not leaves_equal(target.params, ts1.params)


def test_exported_numpy_policy_matches_jax_state_obs(tmp_path: Any) -> None:
    """policy.npz with the running normaliser folded into the first layer gives the JAX action within 1e-5."""
    env = PointProbe(horizon=5)
    learner = ppo.Learner.create(env, PPO_SMALL, SMALL_LOOP.num_envs)
    nets = learner.nets
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    batch = jax.random.normal(jax.random.PRNGKey(2), (500, 2)) * jnp.array([2.0, 0.5]) + jnp.array(
        [1.0, -3.0]
    )
    params = ppo.PPOPolicyParams(running_statistics.update(ts.normalizer, batch), ts.params.policy, None)
    # make the policy output non-trivial (the head is initialised near zero)
    params = params._replace(policy=scale_head(params.policy, 30.0))
    path = _export(str(tmp_path), PPO_SMALL, params, env.action_size, learner.example_obs)
    obs = jax.random.normal(jax.random.PRNGKey(4), (64, 2)) * 3.0
    want = np.asarray(ppo.deterministic_action(nets, params.normalizer, params.policy, obs))
    got = NumpyPolicy(path)(np.asarray(obs))
    assert np.abs(want).max() > 0.1 and np.std(want) > 0.05
    # brax's own inference function takes our (normalizer, policy, value) params
    brax_act, _ = make_inference_fn(nets)(params, deterministic=True)(obs, jax.random.PRNGKey(0))
    np.testing.assert_allclose(brax_act, want, atol=1e-6)
    np.testing.assert_allclose(got, want, atol=1e-5)


def _export(
    path: str, config: ppo.PPOConfig, params: ppo.PPOPolicyParams, action_size: int, example: Any
) -> str:
    """policy.npz of the deterministic policy (normaliser folded in), as the training loop writes it."""
    folded = ppo.deterministic_policy_params(config, params, example)
    return export_policy(
        path, config.policy_network, folded, action_size, example, output_size=2 * action_size
    )


def _final_train_state(run_dir: str, env: Env, config: ppo.PPOConfig, num_envs: int) -> ppo.TrainState:
    """The newest checkpointed training state of a run."""
    learner = ppo.Learner.create(env, config, num_envs)
    return ppo.restore_train_state(run_dir, jax.jit(learner.init)(jax.random.PRNGKey(0)))


@pytest.mark.slow
def test_exported_numpy_policy_matches_jax_image_dict_obs(tmp_path: Any) -> None:
    """Through train() on {"pixels", "state"} observations (CNN encoder; state features after the pixels'):
    the returned params, policy.npz and the JAX policy with its normaliser agree within 1e-5."""
    env = ImageProbeEnv(size=12, obs_type="dict", episode_length=5)
    config = dataclasses.replace(PPO_SMALL, policy_network=TINY_CNN, value_network=TINY_CNN)
    run = dataclasses.replace(SMALL_LOOP, total_steps=BATCH * 2)
    folded, _ = ppo.train(env, config, run, run_dir=str(tmp_path))
    params = ppo.policy_params_of(_final_train_state(str(tmp_path), env, config, run.num_envs))
    assert float(np.abs(np.asarray(params.normalizer.mean["state"])).sum()) > 0  # the normaliser was updated
    example = env.reset(jax.random.PRNGKey(0)).obs
    nets = ppo.make_networks(env.observation_shape, env.action_size, config, example)
    obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(5), 32)).obs
    want = np.asarray(ppo.deterministic_action(nets, params.normalizer, params.policy, obs))
    np.testing.assert_allclose(ppo_policy_action(config, folded, obs, 2), want, atol=1e-5)
    np.testing.assert_allclose(
        NumpyPolicy(str(tmp_path / "policy.npz"))(jax.tree.map(np.asarray, obs)), want, atol=1e-5
    )
    # a larger output layer, so the comparison is not near zero
    params = params._replace(policy=scale_head(params.policy, 30.0))
    want = np.asarray(ppo.deterministic_action(nets, params.normalizer, params.policy, obs))
    got = NumpyPolicy(_export(str(tmp_path / "x.npz"), config, params, 2, example))
    got = got(jax.tree.map(np.asarray, obs))
    assert got.shape == (32, 2) and np.std(want) > 0.05, want
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.mark.slow
def test_ppo_learns_image_probe_from_pixels() -> None:
    """Pixels only, through the CNN encoder: PPO learns to move the dot to the centre (~30 s on 2 CPU cores;
    measured: eval success 0.16 after 5k steps, 1.0 after 20k)."""
    env = ImageProbeEnv(size=12, obs_type="pixels", episode_length=20)
    config = ppo.PPOConfig(
        unroll_length=16,
        num_minibatches=4,
        learning_rate=1e-3,
        discounting=0.95,
        policy_network=TINY_CNN,
        value_network=TINY_CNN,
    )
    run = LoopConfig(
        total_steps=64 * 16 * 25,
        num_envs=64,
        log_every=64 * 16,
        eval_every=64 * 16 * 5,
        eval_episodes=32,
        checkpoint_every=0,
    )
    evals: list[float] = []
    _, metrics = ppo.train(
        env, config, run, progress_fn=lambda s, m: evals.append(m.get("eval/success_rate", -1.0))
    )
    evals = [e for e in evals if e >= 0]
    assert evals[0] < 0.5 and metrics["eval/success_rate"] > 0.8, (evals, metrics)


@pytest.mark.slow
def test_ppo_on_tiny_navigation_env_checkpoints_mjx_state(tmp_path: Any) -> None:
    """PPO on the catheter env ({"pixels", "state"} obs, tiny catheter, impl="jax"): trains, and the whole
    state, mjx.Data with its zero-size leaves included, round-trips through the checkpoint (~6 min on CPU,
    mostly MJX compilation)."""
    from helpers import tiny_jax_env

    env = tiny_jax_env(obs_type="both", image_size=48)
    config = ppo.PPOConfig(unroll_length=4, num_minibatches=2, num_epochs=1)
    run = LoopConfig(
        total_steps=8 * 4 * 2, num_envs=8, eval_episodes=2, eval_max_steps=5, checkpoint_every=8 * 4
    )
    folded, metrics = ppo.train(env, config, run, run_dir=str(tmp_path))
    assert np.isfinite(metrics["train/total_loss"]) and np.isfinite(metrics["eval/episode_reward"])
    ts = _final_train_state(str(tmp_path), env, config, run.num_envs)
    assert int(ts.iteration) == 2
    assert any(x.size == 0 for x in jax.tree.leaves(ts.env_state.data))
    cfg, restored, _ = ppo.restore_policy(str(tmp_path), env)
    assert leaves_equal(restored, folded)


def test_no_evaluation_when_eval_episodes_is_zero() -> None:
    """``eval_episodes=0``: PPO trains and logs without ever evaluating (evaluate.py does it afterwards)."""
    with pytest.raises(ValueError, match="eval_episodes must be >= 0"):
        dataclasses.replace(SMALL_LOOP, eval_episodes=-1)
    logged: list[dict] = []
    run = dataclasses.replace(SMALL_LOOP, eval_episodes=0, checkpoint_every=0)
    _, metrics = ppo.train(
        PointProbe(horizon=3), PPO_SMALL, run, progress_fn=lambda s, m: logged.append(dict(m))
    )
    assert len(logged) == loop.num_iterations(run.total_steps, BATCH)
    assert not any(k.startswith("eval/") for m in logged for k in m) and "train/episode_reward" in metrics
