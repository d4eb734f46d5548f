"""Tests of the shared learner pieces: replay, compact-pixel replay, episode stats, evaluation, export,
NumpyPolicy, checkpoints and logging."""

from __future__ import annotations

import csv
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcath.algos import acting, replay
from mjxcath.algos.checkpoint import (
    Checkpointer,
    CheckpointError,
    config_from_dict,
    config_to_dict,
    latest_checkpoint,
    load_config,
    restore_checkpoint,
    save_config,
)
from mjxcath.algos.evaluation import make_evaluator
from mjxcath.algos.export import export_policy
from mjxcath.algos.logging import CSVLogger, make_progress_fn
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, dummy_obs
from mjxcath.envs.probes import ImageProbeEnv, PointMassEnv
from mjxcath.numpy_policy import NumpyPolicy

# ---- replay ----


def _rows(start: int, u: int, e: int) -> dict[str, jax.Array]:
    """Rows whose value encodes (time, env): v = 100 * t + env."""
    t = jnp.arange(start, start + u)[:, None]
    v = (100 * t + jnp.arange(e)[None, :]).astype(jnp.float32)
    return {"v": v, "vec": jnp.stack([v, -v], axis=-1)}


def test_replay_ring_buffer_wraparound() -> None:
    e, rows = 3, 5
    buf = replay.replay_init(jax.tree.map(lambda x: x[0], _rows(0, 1, e)), rows)
    assert buf.num_rows == rows and buf.num_envs == e
    buf = replay.replay_insert(buf, _rows(0, 2, e))
    assert int(buf.pos) == 2 and int(buf.size) == 2
    buf = replay.replay_insert(buf, _rows(2, 2, e))
    buf = replay.replay_insert(buf, _rows(4, 3, e))  # t = 4, 5, 6: wraps, overwrites t = 0, 1
    assert int(buf.pos) == 2 and int(buf.size) == 5
    np.testing.assert_array_equal(np.asarray(buf.data["v"][:, 0]), [500, 600, 200, 300, 400])
    np.testing.assert_array_equal(np.asarray(buf.data["vec"][1, 2]), [602, -602])
    # logical row 0 is the oldest (t = 2), logical row 4 the newest (t = 6)
    g = replay.gather(buf, jnp.array([0, 4]), jnp.array([1, 2]))
    np.testing.assert_array_equal(np.asarray(g["v"]), [201, 602])
    with pytest.raises(ValueError, match="cannot insert 6 rows into a buffer of 5 rows"):
        replay.replay_insert(buf, _rows(0, 6, e))


def test_replay_sampling_uniform_over_filled() -> None:
    e, rows = 4, 10
    sample = jax.jit(replay.replay_sample, static_argnums=2)
    buf = replay.replay_init(jax.tree.map(lambda x: x[0], _rows(0, 1, e)), rows)
    buf = replay.replay_insert(buf, _rows(0, 6, e))
    s = np.asarray(sample(buf, jax.random.PRNGKey(0), 20_000)["v"])
    t, env = s // 100, s % 100
    assert t.min() == 0 and t.max() == 5 and env.min() == 0 and env.max() == 3  # only filled rows
    counts = np.bincount((t * e + env).astype(int), minlength=24)
    assert counts.min() > 0.7 * 20_000 / 24 and counts.max() < 1.3 * 20_000 / 24
    # after wrapping, only the newest `rows` rows are sampled
    buf = replay.replay_insert(buf, _rows(6, 8, e))  # t = 4..13 remain
    t = np.asarray(sample(buf, jax.random.PRNGKey(1), 20_000)["v"]) // 100
    assert t.min() == 4 and t.max() == 13
    assert replay.nbytes_per_transition(buf) == 12.0  # v: 4 bytes, vec: 8 bytes


def _python_nstep(r: np.ndarray, d: np.ndarray, term: np.ndarray, gamma: float) -> tuple[float, float, int]:
    ret, m = 0.0, 0
    for k in range(len(r)):
        ret += gamma**k * r[k]
        m = k
        if d[k]:
            break
    return ret, gamma ** (m + 1) * (1.0 - term[m]), m


def test_nstep_targets_match_python_loop() -> None:
    rng = np.random.default_rng(0)
    b, n, gamma = 64, 4, 0.9
    r = rng.normal(size=(b, n)).astype(np.float32)
    d = (rng.random((b, n)) < 0.3).astype(np.float32)
    term = d * (rng.random((b, n)) < 0.5)  # a done step is a termination or a truncation
    ret, disc, last = replay.nstep_targets(jnp.asarray(r), jnp.asarray(d), jnp.asarray(term), gamma)
    for i in range(b):
        want = _python_nstep(r[i], d[i], term[i], gamma)
        np.testing.assert_allclose([float(ret[i]), float(disc[i])], want[:2], rtol=1e-5, atol=1e-6)
        assert int(last[i]) == want[2]


def test_nstep_sampling_uses_consecutive_steps_across_wraparound() -> None:
    e, rows, n, gamma = 2, 7, 3, 0.5
    rng = np.random.default_rng(1)
    total_t = 12
    rew = rng.normal(size=(total_t, e)).astype(np.float32)
    done = (rng.random((total_t, e)) < 0.3).astype(np.float32)
    term = done * (rng.random((total_t, e)) < 0.5)
    ids = (100 * np.arange(total_t)[:, None] + np.arange(e)[None]).astype(np.float32)

    def tr(t0: int, t1: int) -> acting.Transition:
        s = slice(t0, t1)
        return acting.Transition(
            obs=jnp.asarray(ids[s]),
            action=jnp.zeros((t1 - t0, e, 1)),
            reward=jnp.asarray(rew[s]),
            done=jnp.asarray(done[s]),
            terminated=jnp.asarray(term[s]),
            next_obs=jnp.asarray(ids[s] + 0.5),
            extras={},
        )

    buf = replay.replay_init(jax.tree.map(lambda x: x[0], tr(0, 1)), rows)
    for t0 in range(0, total_t, 4):
        buf = replay.replay_insert(buf, tr(t0, t0 + 4))
    batch, ret, disc = replay.replay_sample_nstep(buf, jax.random.PRNGKey(2), 256, n, gamma)
    for obs, nxt, g, dc in zip(
        np.asarray(batch.obs), np.asarray(batch.next_obs), np.asarray(ret), np.asarray(disc), strict=True
    ):
        t, env = int(obs) // 100, int(obs) % 100
        assert total_t - rows <= t <= total_t - n  # window inside the stored rows
        want_ret, want_disc, m = _python_nstep(
            rew[t : t + n, env], done[t : t + n, env], term[t : t + n, env], gamma
        )
        np.testing.assert_allclose([g, dc], [want_ret, want_disc], rtol=1e-5, atol=1e-6)
        assert nxt == ids[t + m, env] + 0.5


def obs_batch(obs: object) -> tuple[int, int]:
    """(E, 2): the action shape for a batch of image or dict observations."""
    leaf = obs["pixels"] if isinstance(obs, dict) else obs
    return (leaf.shape[0], 2)


def test_obs_codec_compacts_only_pixel_observations() -> None:
    from tests.helpers import tiny_jax_env

    # the navigation env has render_from_state whatever its obs_type: state observations are stored as they are
    assert not acting.make_obs_codec(tiny_jax_env(obs_type="state"), compact_pixels=True).compact
    assert acting.make_obs_codec(tiny_jax_env(obs_type="pixels"), compact_pixels=True).compact
    assert acting.make_obs_codec(tiny_jax_env(obs_type="both"), compact_pixels=True).compact


def test_compact_pixel_replay_rerenders_same_images() -> None:
    for obs_type in ("dict",):  # the array-obs path is exercised by tests/test_ddpg.py (image probe)
        env = ImageProbeEnv(size=36, obs_type=obs_type, episode_length=4)
        codec = acting.make_obs_codec(env, compact_pixels=True)
        assert codec.compact
        e = 3
        state = acting.batched_reset(env, jax.random.PRNGKey(0), e)
        stats = acting.init_episode_stats(state)
        policy = lambda ps, obs, key: (jax.random.uniform(key, obs_batch(obs), minval=-1, maxval=1), ps, {})
        plain = acting.make_obs_codec(env, compact_pixels=False)

        @jax.jit
        def unroll_both(state, stats, env=env, codec=codec, plain=plain, policy=policy):  # noqa: ANN001, ANN202
            key = jax.random.PRNGKey(1)
            traj = acting.unroll(env, codec, policy, state, None, stats, key, 9)[3]
            return traj, acting.unroll(env, plain, policy, state, None, stats, key, 9)[3]

        traj, ref = unroll_both(state, stats)
        assert float(ref.done.sum()) > 0  # episodes ended, so next_obs came from final_render_state
        stored = traj.obs["pixels"] if obs_type == "dict" else traj.obs
        assert stored.dtype == jnp.float16 and stored.shape == (9, e, 2)
        buf = replay.replay_init(jax.tree.map(lambda x: x[0], traj), 16)
        buf = replay.replay_insert(buf, traj)
        row, env_idx = jnp.arange(9).repeat(e), jnp.tile(jnp.arange(e), 9)
        sample = replay.gather(buf, row, env_idx)
        decoded = jax.jit(codec.decode)
        for got, want in ((decoded(sample.obs), ref.obs), (decoded(sample.next_obs), ref.next_obs)):
            want = jax.tree.map(lambda x: x.reshape((-1, *x.shape[2:])), want)
            jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), got, want)


# ---- episode statistics and evaluation ----


def test_episode_stats_match_python_loop() -> None:
    env = PointMassEnv(episode_length=5)
    e, steps = 4, 13
    state = acting.batched_reset(env, jax.random.PRNGKey(3), e)
    stats = acting.init_episode_stats(state)
    actions = jax.random.uniform(jax.random.PRNGKey(4), (steps, e, 2), minval=-1, maxval=1)
    episodes: list[tuple[float, int, float, float]] = []
    all_rewards, all_forces = [], []
    run = [[0.0, 0, 0.0, -np.inf] for _ in range(e)]
    step = jax.jit(
        lambda s, st, a: (lambda n: (n, acting.update_episode_stats(st, n)))(acting.batched_step(env, s, a))
    )
    for t in range(steps):
        state, stats = step(state, stats, actions[t])
        for i in range(e):
            w = float(state.metrics["wall_force"][i])
            all_rewards.append(float(state.reward[i]))
            all_forces.append(w)
            run[i] = [run[i][0] + float(state.reward[i]), run[i][1] + 1, run[i][2] + w, max(run[i][3], w)]
            if state.done[i]:
                episodes.append((run[i][0], run[i][1], run[i][2] / run[i][1], run[i][3]))
                run[i] = [0.0, 0, 0.0, -np.inf]
    summary = acting.summarize_episode_stats(stats)
    ep = np.array(episodes)
    assert float(summary["train/episodes"]) == len(episodes) >= e
    np.testing.assert_allclose(float(summary["train/episode_reward"]), ep[:, 0].mean(), rtol=1e-5)
    np.testing.assert_allclose(float(summary["train/episode_length"]), ep[:, 1].mean(), rtol=1e-6)
    np.testing.assert_allclose(float(summary["train/wall_force"]), ep[:, 2].mean(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(float(summary["train/wall_force_max"]), ep[:, 3].mean(), rtol=1e-5, atol=1e-7)
    # per-step means over every step, finished episode or not (13 steps x 4 envs)
    np.testing.assert_allclose(float(summary["train/step_reward"]), np.mean(all_rewards), rtol=1e-5)
    np.testing.assert_allclose(
        float(summary["train/step/wall_force"]), np.mean(all_forces), rtol=1e-5, atol=1e-7
    )
    cleared = acting.summarize_episode_stats(acting.reset_episode_aggregates(stats))
    assert np.isnan(float(cleared["train/episode_reward"])) and np.isnan(float(cleared["train/step_reward"]))


def test_evaluation_with_known_policies() -> None:
    env = PointMassEnv(episode_length=20)
    idle = make_evaluator(env, lambda p, obs: jnp.zeros((obs.shape[0], 2)), num_episodes=8, max_steps=100)
    m = idle(None, jax.random.PRNGKey(0))
    # an idle policy either succeeds on its first step (a start within the success radius) or times out at 20
    rate = float(m["eval/success_rate"])
    np.testing.assert_allclose(float(m["eval/episode_length"]), rate * 1 + (1 - rate) * 20, rtol=1e-6)
    np.testing.assert_allclose(
        float(m["eval/episode_seconds"]), float(m["eval/episode_length"]) * env.dt, rtol=1e-6
    )
    greedy = lambda p, obs: jnp.clip((obs[:, 2:] - obs[:, :2]) / 0.1, -1.0, 1.0)
    m = make_evaluator(env, greedy, num_episodes=16, max_steps=100)(None, jax.random.PRNGKey(1))
    assert float(m["eval/success_rate"]) == 1.0
    assert float(m["eval/episode_length"]) < 20 and float(m["eval/wall_force_max"]) == 0.0
    # all succeeded: time to target is the mean episode time
    np.testing.assert_allclose(float(m["eval/success_seconds"]), float(m["eval/episode_seconds"]), rtol=1e-5)
    # reward = -distance per step then +10: bounded by 10 minus the path length
    assert 0.0 < float(m["eval/episode_reward"]) < 10.0
    # a policy that never succeeds has no time to target
    away = lambda p, obs: -greedy(p, obs)
    m2 = make_evaluator(env, away, num_episodes=4, max_steps=10)(None, jax.random.PRNGKey(2))
    assert float(m2["eval/success_rate"]) == 0.0  # key 2: no episode starts within the success radius
    assert np.isnan(float(m2["eval/success_seconds"]))


# ---- export / NumpyPolicy ----


@pytest.mark.parametrize(
    "obs_kind,net,output_size",
    [
        ("image", NetworkConfig(hidden=(32,), cnn_dense=32, activation="elu"), 2),
        ("state", NetworkConfig(hidden=(32, 32), state_hidden=(16,), activation="tanh"), 4),  # PPO-like head
        ("dict128", NetworkConfig(hidden=(64,)), 2),  # the paper's NatureCNN on 128x128 greyscale + state
    ],
)
def test_numpy_policy_matches_jax(
    tmp_path: os.PathLike, obs_kind: str, net: NetworkConfig, output_size: int
) -> None:
    rng = np.random.default_rng(0)
    b, a = 5, 2
    if obs_kind == "image":
        obs = rng.integers(0, 256, (b, 36, 36, 3), dtype=np.uint8)
    elif obs_kind == "state":
        obs = rng.normal(size=(b, 7)).astype(np.float32)
    else:
        obs = {
            "pixels": rng.integers(0, 256, (b, 36, 36, 3), dtype=np.uint8),
            "state": rng.normal(size=(b, 5)),
        }
        obs["state"] = obs["state"].astype(np.float32)
    example = jax.tree.map(lambda x: x[0], obs)
    module = PolicyNetwork(net, output_size)
    params = jax.jit(module.init)(jax.random.PRNGKey(1), dummy_obs(None, example))
    # non-trivial head so that the tanh is not in its linear regime
    params = jax.tree.map(lambda x: x * 30.0 if x.ndim == 2 and x.shape[-1] == output_size else x, params)
    raw = np.asarray(jax.jit(module.apply)(params, obs))
    want = np.tanh(raw[:, :a])
    path = export_policy(str(tmp_path), net, params, a, example, output_size)
    policy = NumpyPolicy(path)
    got = policy(obs)
    assert got.shape == (b, a) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, atol=1e-5)
    got_raw = policy.raw(obs)  # the pre-tanh head output, all output_size columns
    assert got_raw.shape == (b, output_size) and got_raw.dtype == np.float32
    assert np.abs(raw - np.tanh(raw)).max() > 1e-2  # raw is not the tanh'd action: the test tells them apart
    np.testing.assert_allclose(got_raw, raw, rtol=1e-5, atol=1e-4)
    assert policy.raw(example).shape == (output_size,)
    single = policy(example)  # unbatched
    assert single.shape == (a,)
    np.testing.assert_allclose(single, want[0], atol=1e-5)


def test_numpy_policy_imports_only_numpy() -> None:
    """``mjxcath.numpy_policy`` (with the ``mjxcath`` modules it uses) loads no JAX, flax, MuJoCo or brax."""
    import subprocess
    import sys

    code = (
        "import sys, mjxcath.numpy_policy\n"
        "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'jax', 'flax', 'mujoco', 'brax', 'optax'})\n"
        "assert not heavy, heavy"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


# ---- checkpoints and logging ----


@dataclasses.dataclass(frozen=True)
class _Cfg:
    lr: float = 1e-3
    sizes: tuple[int, ...] = (4, 5)
    net: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)


def test_checkpoint_roundtrip_and_config_json(tmp_path: os.PathLike) -> None:
    run = str(tmp_path)
    assert latest_checkpoint(run) is None
    state = {"w": jnp.arange(4.0), "key": jax.random.PRNGKey(3), "n": jnp.int32(7), "none": None}
    ckpt = Checkpointer(run, max_to_keep=2)
    for step in (10, 20, 30):
        ckpt.save(step, {**state, "w": state["w"] * (step // 10), "n": state["n"] * (step // 10)})
    ckpt.close()
    assert latest_checkpoint(run) == 30
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["20", "30"]
    restored = restore_checkpoint(run, state)
    np.testing.assert_array_equal(np.asarray(restored["w"]), np.arange(4.0) * 3)
    assert restored["key"].dtype == jnp.uint32 and int(restored["n"]) == 21
    np.testing.assert_array_equal(
        np.asarray(restore_checkpoint(run, state, step=20)["w"]), np.arange(4.0) * 2
    )

    cfg = _Cfg(lr=0.5, sizes=(1, 2, 3), net=NetworkConfig(hidden=(7,), activation="tanh"))
    save_config(run, cfg, "test")
    algo, back = load_config(run, _Cfg)
    assert algo == "test" and back == cfg and isinstance(back.net.hidden, tuple)
    assert config_from_dict(_Cfg, config_to_dict(cfg)) == cfg
    with pytest.raises(ValueError, match=r"unknown _Cfg fields in saved config: \['bogus'\]"):
        config_from_dict(_Cfg, {"bogus": 1})


def test_restore_leaves_out_fields_sized_by_the_batch(tmp_path: os.PathLike) -> None:
    """``skip``: a state saved with 8 envs restores its parameters into a 2-env target; the skipped field is the
    target's own. Without ``skip`` the shapes do not fit and the checkpoint cannot be read."""
    run = str(tmp_path)
    saved = {"params": {"w": jnp.arange(3.0)}, "env_state": jnp.ones((8, 5)), "n": jnp.int32(4)}
    ckpt = Checkpointer(run)
    ckpt.save(1, saved)
    ckpt.close()
    target = {"params": {"w": jnp.zeros(3)}, "env_state": jnp.zeros((2, 5)), "n": jnp.int32(0)}
    back = restore_checkpoint(run, target, skip=("env_state",))
    np.testing.assert_array_equal(np.asarray(back["params"]["w"]), [0.0, 1.0, 2.0])
    assert int(back["n"]) == 4 and back["env_state"] is target["env_state"]
    with pytest.raises(CheckpointError, match=r"another layout.*: 1: ValueError: Requested shape: \(2, 5\)"):
        restore_checkpoint(run, target)
    assert os.listdir(os.path.join(run, "checkpoints")) == ["1"]  # a reader moves nothing


def test_a_checkpoint_of_another_layout_is_left_in_place(tmp_path: os.PathLike) -> None:
    """A training state with a field more or less than the target's (another version of the code wrote it) is
    not damaged: a writable Checkpointer skips it with a message saying so and moves nothing."""
    run = str(tmp_path)
    ckpt = Checkpointer(run)
    ckpt.save(5, {"params": jnp.arange(3.0), "stats": {"a": jnp.zeros(2), "arch": jnp.zeros(2)}})
    ckpt.close()
    logged: list[str] = []
    ckpt = Checkpointer(run)
    target = {"params": jnp.zeros(3), "stats": {"a": jnp.zeros(2)}}
    with pytest.raises(CheckpointError, match="another layout: written by another version of mjxcath"):
        ckpt.restore(target, log=logged.append)
    ckpt.close()
    assert "left in place" in logged[0] and "moved" not in logged[0]
    assert os.listdir(os.path.join(run, "checkpoints")) == ["5"]
    assert not os.path.exists(os.path.join(run, "checkpoints.corrupt"))


def test_csv_and_tensorboard_logging(tmp_path: os.PathLike) -> None:
    run = str(tmp_path)
    fn = make_progress_fn(run, total_steps=100, progress_bar=False)
    fn(10, {"train/episode_reward": jnp.float32(-1.5)})
    fn(20, {"train/episode_reward": -1.0, "eval/success_rate": np.float32(0.5)})  # new column
    fn.close()
    with open(os.path.join(run, "progress.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [float(r["step"]) for r in rows] == [10.0, 20.0]
    assert float(rows[1]["eval/success_rate"]) == 0.5 and rows[0]["eval/success_rate"] == ""
    assert any(n.startswith("events.out.tfevents") for n in os.listdir(os.path.join(run, "tb")))
    more = CSVLogger(run)  # appending after a restart keeps the header and old rows
    more(30, {"train/episode_reward": 0.0})
    with open(os.path.join(run, "progress.csv")) as f:
        assert len(list(csv.DictReader(f))) == 3


def test_csv_resume_drops_rows_after_the_checkpoint_and_continues_time(tmp_path: os.PathLike) -> None:
    """A resume from the checkpoint at step 20: the interrupted run's rows after it go (they are logged again),
    and ``time`` goes on from the last kept row instead of restarting at 0."""
    run = str(tmp_path)
    with open(os.path.join(run, "progress.csv"), "w") as f:
        f.write("step,time,train/x\n10,5.0,1\n20,7.0,2\n30,9.0,3\n")
    fn = make_progress_fn(run, total_steps=40, initial_step=20, progress_bar=False, tensorboard=False)
    fn(30, {"train/x": 4.0})
    fn(40, {"train/x": 5.0})
    with open(os.path.join(run, "progress.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [float(r["step"]) for r in rows] == [10.0, 20.0, 30.0, 40.0]
    assert [float(r["train/x"]) for r in rows] == [1.0, 2.0, 4.0, 5.0]
    times = [float(r["time"]) for r in rows]
    assert times[:2] == [5.0, 7.0] and 7.0 <= times[2] <= times[3] < 8.0


def test_atomic_open_replaces_whole_or_not_at_all(tmp_path: os.PathLike) -> None:
    """``fileio.atomic_open``: the new content appears only on a clean exit; an error leaves the old file and no
    temporary file behind."""
    from mjxcath.fileio import atomic_open

    path = os.path.join(str(tmp_path), "f.json")
    with atomic_open(path) as f:
        f.write("old")
    with pytest.raises(RuntimeError), atomic_open(path) as f:
        f.write("half")
        raise RuntimeError("killed mid-write")
    with open(path) as f:
        assert f.read() == "old"
    assert os.listdir(str(tmp_path)) == ["f.json"]


def test_loop_config_checks_name_the_field_and_its_range() -> None:
    """``LoopConfig`` refuses bad values with the field and the valid range in the message."""
    from mjxcath.algos.config import LoopConfig

    for bad, msg in (
        ({"total_steps": -5}, r"LoopConfig.total_steps must be >= 1, got -5"),
        ({"num_envs": 0}, r"LoopConfig.num_envs must be >= 1"),
        ({"num_devices": -1}, r"LoopConfig.num_devices must be >= 0 \(0 = all local devices\)"),
        ({"eval_episodes": -1}, r"LoopConfig.eval_episodes must be >= 0 \(0 = no evaluation\)"),
        ({"log_every": -1}, r"LoopConfig.log_every must be >= 0 \(0 = only at the end\)"),
        ({"eval_max_steps": 0}, r"LoopConfig.eval_max_steps must be >= 1"),
        ({"checkpoints_to_keep": 0}, r"LoopConfig.checkpoints_to_keep must be >= 1"),
        ({"num_envs": 6, "num_devices": 4}, "divisible"),
    ):
        with pytest.raises(ValueError, match=msg):
            LoopConfig(**bad)
    assert LoopConfig().num_envs == 1024
    cfg = LoopConfig(seed=3, num_envs=8, eval_every=7)
    assert config_from_dict(LoopConfig, config_to_dict(cfg)) == cfg


@pytest.mark.parametrize("algo", ["ddpg", "ppo"])
def test_algorithm_configs_hold_only_hyper_parameters(algo: str) -> None:
    """DDPG's and PPO's configs have none of the run fields (``LoopConfig``), check their own values with the field
    named, and round-trip through JSON."""
    import importlib

    from mjxcath.algos.config import LoopConfig

    cls = importlib.import_module(f"mjxcath.algos.{algo}").CONFIG_CLASS
    run_fields = {f.name for f in dataclasses.fields(LoopConfig)}
    assert not run_fields & {f.name for f in dataclasses.fields(cls)}
    assert not {"num_timesteps", "num_eval_envs"} & {f.name for f in dataclasses.fields(cls)}
    with pytest.raises(ValueError, match=f"{cls.__name__}.unroll_length must be >= 1, got 0"):
        cls(unroll_length=0)
    cfg = cls(unroll_length=2)
    back = config_from_dict(cls, config_to_dict(cfg))
    assert type(back) is cls and back == cfg
    cfg.check_loop(LoopConfig(num_envs=8))


def test_ppo_minibatches_must_split_the_iteration() -> None:
    from mjxcath.algos.config import LoopConfig
    from mjxcath.algos.ppo import PPOConfig

    with pytest.raises(
        ValueError, match="num_envs \\* unroll_length = 6 \\* 32 is not divisible by num_minibatches = 5"
    ):
        PPOConfig(num_minibatches=5).check_loop(LoopConfig(num_envs=6))


def test_legacy_config_json_splits_into_algorithm_and_loop(tmp_path: os.PathLike) -> None:
    """A run written before the split (one ``config`` entry with the run fields in it, stale fallbacks included)
    loads as an algorithm config and a loop config."""
    import json

    from mjxcath.algos.checkpoint import load_loop_config
    from mjxcath.algos.ddpg import DDPGConfig

    legacy = {**config_to_dict(DDPGConfig(gamma=0.5)), "seed": 2, "num_envs": 16, "total_steps": 99}
    legacy["num_timesteps"] = 99
    with open(os.path.join(str(tmp_path), "config.json"), "w") as f:
        json.dump({"algo": "ddpg", "config": legacy}, f)
    assert load_config(str(tmp_path), DDPGConfig) == ("ddpg", DDPGConfig(gamma=0.5))
    loop = load_loop_config(str(tmp_path))
    assert (loop.seed, loop.num_envs, loop.total_steps) == (2, 16, 99)
