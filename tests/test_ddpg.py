"""DDPG tests: losses against hand-computed numbers, truncation/termination bootstrapping, learning on probe
envs, determinism, compact-pixel training, SIGKILL + resume (the command line: tests/test_cli.py)."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ddpg_bandit_error, ddpg_configs, ddpg_probe_configs

from mjxcath.algos import acting, loop, replay
from mjxcath.algos.checkpoint import latest_checkpoint, restore_checkpoint
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.ddpg import DDPGConfig, Learner, compute_actor_loss, compute_critic_loss, polyak, train
from mjxcath.algos.networks import NetworkConfig
from mjxcath.envs.probes import BanditEnv, ImageProbeEnv, PointMassEnv

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = NetworkConfig(hidden=(16, 16))


def _iterations(cfg: DDPGConfig, run: LoopConfig) -> int:
    return loop.num_iterations(run.total_steps, run.num_envs * cfg.unroll_length)


def _tiny(**kw: object) -> tuple[DDPGConfig, LoopConfig]:
    """Configs that train in a few seconds on CPU (4 envs x 2 steps per iteration)."""
    base = dict(
        num_envs=4,
        unroll_length=2,
        total_steps=96,
        batch_size=32,
        replay_size=80,
        warmup_steps=16,
        learning_starts=16,
        updates_per_iteration=2,
        log_every=8,
        eval_every=0,
        eval_episodes=4,
        eval_max_steps=12,
        checkpoint_every=16,
        actor_network=SMALL,
        critic_network=SMALL,
    )
    base.update(kw)
    return ddpg_configs(**base)


# ---- losses ----


def test_critic_loss_hand_computed() -> None:
    q_fn = lambda p, o, a: (p["w"] * o[:, 0] + a[:, 0])[:, None]  # one critic head: (B, 1)
    params = {"w": jnp.float32(2.0)}
    obs, action = jnp.array([[1.0], [2.0]]), jnp.array([[0.5], [-1.0]])
    ret, discount, next_q = jnp.array([1.0, 0.0]), jnp.array([0.9, 0.0]), jnp.array([2.0, 5.0])
    # Q = [2.5, 3.0], y = [1 + 0.9 * 2, 0 + 0 * 5] = [2.8, 0]
    loss, aux = compute_critic_loss(params, obs, action, ret, discount, next_q, q_fn)
    np.testing.assert_allclose(float(loss), (0.3**2 + 3.0**2) / 2, rtol=1e-6)
    np.testing.assert_allclose([float(aux["q"]), float(aux["target_q"])], [2.75, 1.4], rtol=1e-6)
    # dL/dw = mean(2 (Q - y) o) = (2 * -0.3 * 1 + 2 * 3 * 2) / 2
    grad = jax.grad(lambda p: compute_critic_loss(p, obs, action, ret, discount, next_q, q_fn)[0])(params)
    np.testing.assert_allclose(float(grad["w"]), 5.7, rtol=1e-6)
    # the target is not differentiated, even when next_q depends on the params: with next_q = w * [2, 5],
    # y = [4.6, 0], dL/dw = (2 * -2.1 * 1 + 2 * 3 * 2) / 2 = 3.9 (7.68 if the gradient went through y)
    g2 = jax.grad(lambda p: compute_critic_loss(p, obs, action, ret, discount, p["w"] * next_q, q_fn)[0])(
        params
    )
    np.testing.assert_allclose(float(g2["w"]), 3.9, rtol=1e-6)
    # twin critics: the loss is the mean over both heads; heads Q and Q + 1 give ((0.3^2 + 3^2) + (0.7^2 +
    # 4^2)) / 4, and "q" reports the first head
    twin = lambda p, o, a: jnp.concatenate([q_fn(p, o, a), q_fn(p, o, a) + 1.0], -1)
    loss2, aux2 = compute_critic_loss(params, obs, action, ret, discount, next_q, twin)
    np.testing.assert_allclose(float(loss2), (0.3**2 + 3.0**2 + 0.7**2 + 4.0**2) / 4, rtol=1e-6)
    np.testing.assert_allclose(float(aux2["q"]), 2.75, rtol=1e-6)


def test_actor_loss_hand_computed() -> None:
    preact_fn = lambda p, o: p["k"] * o
    q_fn = lambda p, o, a: -jnp.sum((a - p["c"]) ** 2, axis=-1, keepdims=True)  # (B, 1)
    actor, critic = {"k": jnp.float32(0.5)}, {"c": jnp.float32(1.0)}
    obs = jnp.array([[1.0], [3.0], [8.0]])  # u = [0.5, 1.5, 4.0], a = tanh(u), Q = -(a - 1)^2
    o, u = np.array([1.0, 3.0, 8.0]), np.array([0.5, 1.5, 4.0])
    a = np.tanh(u)
    loss, aux = compute_actor_loss(actor, critic, obs, preact_fn, q_fn)
    np.testing.assert_allclose(float(loss), np.mean((a - 1) ** 2), rtol=1e-6)
    # |u| = [0.5, 1.5, 4]: mean 2, one of three beyond 3 (tanh' = 1 - tanh^2 < 0.01 there)
    np.testing.assert_allclose([float(aux["preact_abs"]), float(aux["saturated"])], [2.0, 1 / 3], rtol=1e-6)
    # dL/dk = mean(2 (a - 1) (1 - a^2) o): the chain rule through the tanh
    grad = jax.grad(lambda p: compute_actor_loss(p, critic, obs, preact_fn, q_fn)[0])(actor)
    want = np.mean(2 * (a - 1) * (1 - a**2) * o)
    np.testing.assert_allclose(float(grad["k"]), want, rtol=1e-5)
    # the penalty adds 0.1 * mean(u^2) = 0.1 * 18.5 / 3 and 0.1 * mean(2 u o) = 0.1 * 74 / 3 to the gradient
    loss_p, _ = compute_actor_loss(actor, critic, obs, preact_fn, q_fn, 0.1)
    np.testing.assert_allclose(float(loss_p), np.mean((a - 1) ** 2) + 0.1 * 18.5 / 3, rtol=1e-6)
    grad_p = jax.grad(lambda p: compute_actor_loss(p, critic, obs, preact_fn, q_fn, 0.1)[0])(actor)
    np.testing.assert_allclose(float(grad_p["k"]), want + 0.1 * 74 / 3, rtol=1e-5)
    # the saturated sample (u = 4) hardly contributes to the plain gradient but fully to the penalty's
    assert abs(2 * (a[2] - 1) * (1 - a[2] ** 2) * o[2]) < 1e-3 * abs(2 * u[2] * o[2])
    np.testing.assert_allclose(float(polyak(jnp.float32(1.0), jnp.float32(3.0), 0.25)), 1.5)


def test_bootstrap_on_truncation_not_termination() -> None:
    """Transitions from a real unroll: truncation keeps the discount and the pre-reset obs; termination zeroes
    the discount. n-step samples are checked against a plain Python loop over the unroll."""
    env = PointMassEnv(episode_length=3, speed=0.5)
    e, t_len, gamma, n = 6, 8, 0.9, 2
    state = acting.batched_reset(env, jax.random.PRNGKey(0), e)
    moving = (jnp.arange(e) >= 3)[:, None]  # envs 0-2 idle (time out), 3-5 go to the goal (terminate)

    def policy(
        t: jax.Array, obs: jax.Array, key: jax.Array
    ) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
        action = jnp.clip((obs[:, 2:] - obs[:, :2]) / 0.5, -1.0, 1.0) * moving
        return action, t + 1, {"id": (100 * t + jnp.arange(e)).astype(jnp.float32)}

    codec = acting.make_obs_codec(env, False)
    stats = acting.init_episode_stats(state)
    run = jax.jit(
        lambda s: acting.unroll(env, codec, policy, s, jnp.int32(0), stats, jax.random.PRNGKey(1), t_len)
    )
    traj = run(state)[3]
    tr = jax.tree.map(np.asarray, traj)
    trunc_steps = np.argwhere(tr.done * (1 - tr.terminated))
    assert len(trunc_steps) > 0 and tr.terminated.sum() > 0
    for t, i in trunc_steps:
        # next_obs is the ended episode's last obs (idle: the obs before the step), not the reset obs
        np.testing.assert_array_equal(tr.next_obs[t, i], tr.obs[t, i])
        if t + 1 < t_len:
            assert not np.array_equal(tr.next_obs[t, i], tr.obs[t + 1, i])
    buf = replay.replay_insert(replay.replay_init(jax.tree.map(lambda x: x[0], traj), t_len), traj)
    batch, ret, disc = jax.jit(replay.replay_sample_nstep, static_argnums=(2, 3, 4))(
        buf, jax.random.PRNGKey(2), 200, n, gamma
    )
    checked_term = checked_trunc = 0
    for k, ident in enumerate(np.asarray(batch.extras["id"]).astype(int)):
        t, i = ident // 100, ident % 100
        want_r, m = 0.0, 0
        for j in range(n):
            want_r += gamma**j * tr.reward[t + j, i]
            m = j
            if tr.done[t + j, i]:
                break
        want_d = 0.0 if tr.terminated[t + m, i] else gamma ** (m + 1)
        checked_term += int(tr.terminated[t + m, i] > 0)
        checked_trunc += int(tr.done[t + m, i] > 0 and tr.terminated[t + m, i] == 0)
        np.testing.assert_allclose([float(ret[k]), float(disc[k])], [want_r, want_d], rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(batch.next_obs[k]), tr.next_obs[t + m, i])
    assert checked_term > 0 and checked_trunc > 0


# ---- learning ----


@pytest.mark.slow
def test_ddpg_solves_bandit() -> None:
    """Reaches the known optimum a*(c) = 0.5 c + (0.3, -0.2) of the 1-step contextual bandit."""
    env = BanditEnv()
    cfg, run = ddpg_probe_configs(checkpoint_every=0)
    params, metrics = train(env, cfg, run)
    err = ddpg_bandit_error(env, cfg, run, params)
    assert err < 0.15, err
    assert metrics["eval/distance"] < 0.15 and metrics["eval/episode_reward"] > -0.03


@pytest.mark.slow
def test_ddpg_solves_pointmass() -> None:
    """Point-mass reaching with the paper-like reward: success in most evaluation episodes."""
    env = PointMassEnv()
    e, iters = 16, 1500
    cfg, run = ddpg_probe_configs(
        total_steps=e * iters,
        batch_size=256,
        replay_size=e * 2000,
        warmup_steps=e * 50,
        learning_starts=e * 50,
        gamma=0.95,
        n_step=3,
        tau=0.01,
        log_every=e * 500,
        eval_episodes=64,
        eval_max_steps=30,
        checkpoint_every=0,
    )
    _, metrics = train(env, cfg, run)
    assert metrics["eval/success_rate"] >= 0.9, metrics


@pytest.mark.slow
def test_deterministic_for_a_seed_with_ou_nstep_shared_encoder() -> None:
    """Same seed -> bit-identical training; different seed -> different. (Full ``train()`` runs in separate
    processes are compared in the SIGKILL test.)"""
    cfg, run = _tiny(noise_type="ou", noise_std=0.5, noise_std_max=1.0, n_step=3, shared_encoder=True)
    learner = Learner.create(PointMassEnv(episode_length=10), cfg, run.num_envs)
    init, chunk = jax.jit(learner.init), jax.jit(learner.train_chunk)
    runs = [chunk(init(jax.random.PRNGKey(seed)), jnp.int32(_iterations(cfg, run))) for seed in (0, 0, 1)]
    (a, ma), (b, mb), (c, _) = runs
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)), a, b)
    assert float(ma["train/critic_loss"]) == float(mb["train/critic_loss"]) and float(ma["train/updates"]) > 0
    assert np.isfinite(float(ma["train/critic_loss"])) and float(jnp.abs(a.noise).sum()) > 0
    assert not np.array_equal(
        np.asarray(a.actor_params["params"]["head"]["kernel"]),
        np.asarray(c.actor_params["params"]["head"]["kernel"]),
    )
    assert "encoder" not in a.actor_params["params"]  # shared: the actor owns no encoder


@pytest.mark.slow
def test_preact_penalty_shrinks_the_actor_outputs() -> None:
    """``actor_preact_penalty`` reaches the actor's update: from one seed, a strong penalty leaves the pre-tanh
    outputs smaller than plain DDPG does, and the training metrics report them."""
    cfg, run = _tiny(total_steps=400, actor_lr=1e-2)
    env = PointMassEnv(episode_length=10)
    out = {}
    for pen in (0.0, 10.0):
        learner = Learner.create(env, dataclasses.replace(cfg, actor_preact_penalty=pen), run.num_envs)
        ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
        ts, m = jax.jit(learner.train_chunk)(ts, jnp.int32(_iterations(cfg, run)))
        u = learner.nets.preact(ts.actor_params, ts.critic_params, ts.env_state.obs)
        out[pen] = (float(jnp.abs(u).mean()), float(m["train/preact_abs"]), float(m["train/saturated"]))
    assert out[10.0][0] < 0.5 * out[0.0][0], out
    assert out[10.0][1] < out[0.0][1] and 0.0 <= out[0.0][2] <= 1.0, out
    for bad in (-1e-3, float("nan")):
        with pytest.raises(ValueError, match="actor_preact_penalty must be >= 0"):
            _tiny(actor_preact_penalty=bad)


@pytest.mark.slow
def test_compact_pixel_training() -> None:
    """DDPG iterations from images with render-state replay (CNN actor and critic, re-rendered batches)."""
    env = ImageProbeEnv(size=36, episode_length=8)
    cnn = NetworkConfig(cnn_channels=(4, 4, 4), cnn_dense=8, hidden=(8,))
    cfg, run = _tiny(actor_network=cnn, critic_network=cnn, total_steps=24)
    learner = Learner.create(env, cfg, run.num_envs)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    assert learner.codec.compact and ts.buffer.data.obs.dtype == jnp.float16
    assert (
        replay.nbytes_per_transition(ts.buffer) < 100
    )  # 2 x float16 (2,) obs instead of 2 x 1296-byte images
    before = ts.actor_params
    ts, metrics = jax.jit(learner.train_chunk)(ts, jnp.int32(_iterations(cfg, run)))
    assert np.isfinite(float(metrics["train/critic_loss"])) and float(metrics["train/updates"]) > 0
    assert not np.array_equal(
        np.asarray(before["params"]["encoder"]["cnn_obs"]["conv_0"]["kernel"]),
        np.asarray(ts.actor_params["params"]["encoder"]["cnn_obs"]["conv_0"]["kernel"]),
    )


# ---- resume after SIGKILL ----

_CHILD = r"""
import json, sys, time
from mjxcath.algos.ddpg import DDPGConfig, train
from mjxcath.algos.checkpoint import config_from_dict
from mjxcath.algos.config import LoopConfig
from mjxcath.envs.probes import PointMassEnv
run_dir, resume, pause = sys.argv[1], sys.argv[2] == "1", float(sys.argv[3])
cfg = config_from_dict(DDPGConfig, json.loads(sys.argv[4]))
run = config_from_dict(LoopConfig, json.loads(sys.argv[5]))
train(PointMassEnv(episode_length=10), cfg, run, run_dir=run_dir, resume=resume,
      progress_fn=lambda step, metrics: time.sleep(pause))
"""


def _child(
    run_dir: str, resume: bool, pause: float, cfgs: tuple[DDPGConfig, LoopConfig], cache: str
) -> subprocess.Popen:
    args = [
        sys.executable,
        "-c",
        _CHILD,
        run_dir,
        "1" if resume else "0",
        str(pause),
        *(json.dumps(dataclasses.asdict(c)) for c in cfgs),
    ]
    env = {
        **os.environ,
        "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
        # later children reuse the first one's compiled executables (same HLO -> same code)
        "JAX_COMPILATION_CACHE_DIR": cache,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


@pytest.mark.slow
def test_sigkill_resume_matches_uninterrupted_run(tmp_path: os.PathLike) -> None:
    cfgs = cfg, run = _tiny(
        noise_type="ou", n_step=2, checkpoint_every=32
    )  # checkpoints after iterations 4, 8, 12
    killed, straight = os.path.join(str(tmp_path), "killed"), os.path.join(str(tmp_path), "straight")
    cache = os.path.join(str(tmp_path), "xla_cache")
    victim = _child(
        killed, False, 0.5, cfgs, cache
    )  # sleeps 0.5 s per log (= per iteration): time to kill it
    deadline = time.time() + 240
    while latest_checkpoint(killed) is None:
        assert victim.poll() is None, victim.communicate()[0].decode()[-3000:]
        assert time.time() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    assert victim.poll() is None, "the run finished before it could be killed"
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    first = latest_checkpoint(killed)
    final = _iterations(cfg, run) * run.num_envs * cfg.unroll_length
    assert first is not None and first < final
    resumed, ref = _child(killed, True, 0.0, cfgs, cache), _child(straight, False, 0.0, cfgs, cache)
    for proc in (ref, resumed):
        out = proc.communicate(timeout=240)[0].decode()
        assert proc.returncode == 0, out[-3000:]
    assert latest_checkpoint(killed) == latest_checkpoint(straight) == final
    env = PointMassEnv(episode_length=10)
    abstract = jax.eval_shape(Learner.create(env, cfg, run.num_envs).init, jax.random.PRNGKey(run.seed))
    a, b = restore_checkpoint(killed, abstract), restore_checkpoint(straight, abstract)
    assert int(a.iteration) == int(b.iteration) == _iterations(cfg, run)
    for field in (
        "actor_params",
        "critic_params",
        "target_actor_params",
        "target_critic_params",
        "buffer",
        "noise",
    ):
        jax.tree.map(
            lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)),
            getattr(a, field),
            getattr(b, field),
        )
    with open(os.path.join(killed, "config.json")) as f:
        saved = json.load(f)
    assert saved["config"]["n_step"] == 2 and saved["loop"]["checkpoint_every"] == 32


# ---- evaluation ----


def test_no_evaluation_when_eval_episodes_is_zero() -> None:
    """``eval_episodes=0`` trains without evaluating (the policy is evaluated afterwards, batched with others)."""
    with pytest.raises(ValueError, match="eval_episodes must be >= 0"):
        LoopConfig(eval_episodes=-1)
    e = 8
    cfg, run = ddpg_configs(
        num_envs=e, total_steps=e * 4, batch_size=8, replay_size=e * 8, warmup_steps=e, learning_starts=e,
        updates_per_iteration=1,
        log_every=e * 2, eval_every=e * 2, eval_episodes=0, checkpoint_every=0,
        actor_network=NetworkConfig(hidden=(8,)), critic_network=NetworkConfig(hidden=(8,)),
    )  # fmt: skip
    logged: list[dict] = []
    _, metrics = train(BanditEnv(), cfg, run, progress_fn=lambda s, m: logged.append(dict(m)))
    assert logged and not any(k.startswith("eval/") for m in logged for k in m)
    assert "train/critic_loss" in metrics and not any(k.startswith("eval/") for k in metrics)
