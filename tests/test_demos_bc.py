"""The scripted expert (``mjxcath.envs.expert``), expert demonstrations (``mjxcath.algos.demos``), behaviour
cloning (``mjxcath.algos.bc``) and the learners starting from them (``--init-actor``, ``--demos``)."""

from __future__ import annotations

import dataclasses
import json
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjxcath
from mjxcath.algos import acting, bc, demos
from mjxcath.algos.acting import Transition
from mjxcath.algos.ddpg import DDPGConfig, Learner
from mjxcath.algos.export import export_policy
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, dummy_obs
from mjxcath.envs.expert import ExpertConfig, ScriptedExpert
from mjxcath.policy_file import PolicyFileError

STEPS, ENVS = 100, 4


@pytest.fixture(scope="module")
def arch1():
    return mjxcath.make("navigate", phantom="arch1", obs_type="state", impl="c", num_envs=ENVS)


@pytest.fixture(scope="module")
def recorded(arch1, tmp_path_factory):
    """``STEPS`` steps of ``ENVS`` arch1 envs driven by the expert without noise, and the file they went to."""
    expert = ScriptedExpert(arch1)
    rows = demos.record_expert(arch1, expert.act, expert.init(), jax.random.PRNGKey(0), ENVS, STEPS)
    path = str(tmp_path_factory.mktemp("demos") / "arch1.npz")
    demos.save_demo(path, rows, {"env": dataclasses.asdict(arch1.config), "source": "test"})
    return rows, path


def test_the_expert_reaches_the_bca_of_arch1_and_its_demonstrations_record_it(recorded) -> None:
    rows, path = recorded
    assert rows.action.shape == (STEPS, ENVS, 2) and rows.obs.shape[:2] == (STEPS, ENVS)
    # without noise the applied action is the expert's own
    np.testing.assert_array_equal(rows.action, rows.extras["expert_action"])
    won = rows.extras["success"] > 0
    assert won.any(axis=0).sum() >= 3, (
        "the expert should reach the target in most of 4 arch1 episodes in 100 steps"
    )
    np.testing.assert_array_equal(rows.terminated[won], 1.0)  # success terminates and pays eq. (1)'s bonus
    assert (rows.reward[won] > 9.0).all()
    keep = demos.successful(rows)
    first = np.argmax(won, axis=0)
    for e in np.flatnonzero(won.any(axis=0)):
        assert keep[: first[e] + 1, e].all()  # the first episode, up to its success, is kept
    loaded, meta = demos.load_demo(path)
    assert meta["source"] == "test"
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(rows), strict=True):
        np.testing.assert_array_equal(a, b)
    assert set(loaded.extras) == {"expert_action", "success"}


def test_the_expert_backs_out_of_wrong_branches_and_turns_when_stuck() -> None:
    env = mjxcath.make("navigate", phantom="arch2", obs_type="state", impl="c", num_envs=1)
    expert = ScriptedExpert(env)
    lumen, lines = env.scene.phantom.lumen, env.scene.phantom.centerlines
    wrong, act = jax.jit(expert.in_wrong_branch), jax.jit(expert.act)
    assert not wrong(jnp.asarray(lines["bca"][-5, :3], jnp.float32))
    assert not wrong(jnp.asarray(lines["bca"][3, :3], jnp.float32))  # the shared root
    assert wrong(jnp.asarray(lines["lcca"][-5, :3], jnp.float32))
    assert wrong(jnp.asarray(lumen["aorta"][-5, :3], jnp.float32))  # the descending aorta
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    c = expert.config
    _, m = act(state, expert.init())
    assert int(m.stalled) == 0 and int(m.retract) == 0  # first step: progress from -inf
    stuck = m.replace(stalled=jnp.asarray(c.stall_steps, jnp.int32), best_arc=m.best_arc + 1.0)
    action, m2 = act(state, stuck)
    np.testing.assert_allclose(action, [c.push, c.spin], atol=1e-6)
    assert int(m2.stalled) == c.stall_steps + 1
    action, m3 = act(state, m.replace(retract=jnp.asarray(4, jnp.int32)))
    np.testing.assert_allclose(action, [c.pull, c.spin], atol=1e-6)
    assert int(m3.retract) == 3
    # a state that ends an episode (an auto-reset one) starts the memory again
    _, m4 = act(state.replace(done=jnp.ones(())), stuck)
    assert int(m4.stalled) == 0
    with pytest.raises(ValueError, match="tip_link must be an integer >= 1"):
        ExpertConfig(tip_link=0)


def _column(values: list[float], done_at: list[int], won_at: list[int]) -> Transition:
    t = len(values)
    done = np.zeros((t, 1), np.float32)
    done[done_at, 0] = 1
    success = np.zeros((t, 1), np.float32)
    success[won_at, 0] = 1
    obs = np.asarray(values, np.float32).reshape(t, 1, 1)
    return Transition(
        obs=obs,
        action=np.zeros((t, 1, 2), np.float32),
        reward=success * 10,
        done=done,
        terminated=success,
        next_obs=obs + 0.5,
        extras={"success": success},
    )


def test_successful_steps_and_replay_rows_by_hand() -> None:
    col = _column([0, 1, 2, 3, 4, 5, 6], done_at=[1, 4], won_at=[4])
    # episode [0, 1] timed out, [2, 3, 4] reached the target, [5, 6] never ended
    np.testing.assert_array_equal(demos.successful(col)[:, 0], [0, 0, 1, 1, 1, 0, 0])
    other = _column([10, 11, 12], done_at=[], won_at=[])
    rows = demos.replay_rows([col, other], num_envs=3)
    # 7 + 3 = 10 steps laid end to end, cut into 3 runs of 3 (the 10th left out)
    np.testing.assert_array_equal(rows.obs[..., 0].T, [[0, 1, 2], [3, 4, 5], [6, 10, 11]])
    # ends: the column's own (1, 4), its last step (6, a truncation), and the last step of every run
    np.testing.assert_array_equal(rows.done.T, [[0, 1, 1], [0, 1, 1], [1, 0, 1]])
    np.testing.assert_array_equal(rows.terminated.T, [[0, 0, 0], [0, 1, 0], [0, 0, 0]])
    np.testing.assert_array_equal(rows.next_obs[..., 0].T, rows.obs[..., 0].T + 0.5)
    with pytest.raises(ValueError, match="fewer than the 11 envs"):
        demos.replay_rows([col, other], num_envs=11)


def test_demonstrations_refuse_another_task_and_a_too_small_buffer(arch1, recorded) -> None:
    rows, path = recorded
    learner = Learner.create(arch1, DDPGConfig(replay_size=4 * 100), ENVS)
    ts = learner.init(jax.random.PRNGKey(0))
    loaded = demos.load_demos([path])
    out = demos.buffer_rows(loaded, arch1, learner.codec, ts.buffer)
    assert out.done.shape == (STEPS, ENVS)
    small = Learner.create(arch1, DDPGConfig(replay_size=4 * 50), ENVS)
    with pytest.raises(ValueError, match="more than the replay buffer's 200"):
        demos.buffer_rows(loaded, arch1, small.codec, small.init(jax.random.PRNGKey(0)).buffer)
    other = [(d, {**m, "env": {**m["env"], "phantom": "arch2", "delta": 0.01}}) for d, m in loaded]
    with pytest.raises(
        ValueError, match="recorded on another task .phantom: recorded 'arch2', this env 'arch1'"
    ):
        demos.buffer_rows(other, arch1, learner.codec, ts.buffer)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        demos.load_demos([path + ".missing"])
    # a target left at None is the phantom's first: the same task as naming it
    named = [(d, {**m, "env": {**m["env"], "target": "bca"}}) for d, m in loaded]
    assert demos.buffer_rows(named, arch1, learner.codec, ts.buffer).done.shape == (STEPS, ENVS)
    ends = [(d, {**m, "env": {**m["env"], "divergence": "terminate"}}) for d, m in loaded]
    with pytest.raises(ValueError, match="divergence: recorded 'terminate', this env 'truncate'"):
        demos.buffer_rows(ends, arch1, learner.codec, ts.buffer)


def test_behaviour_cloning_fits_and_starts_ddpg_and_ppo(tmp_path) -> None:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(512, 3)).astype(np.float32)
    target = np.tanh(obs[:, :2] @ np.array([[0.8, -0.5], [0.3, 0.9]], np.float32))
    net = NetworkConfig(hidden=(32,))
    cfg = bc.BCConfig(steps=600, batch_size=64, learning_rate=3e-3, augment_shift=0, network=net)
    params, history = bc.fit(cfg, obs, target, acting.ObsCodec(), log_every=200)
    assert [h["step"] for h in history] == [200, 400, 600]
    # the head starts near 0, where the loss is the mean squared target
    assert history[-1]["loss"] < 0.02 * np.mean(np.sum(target**2, axis=-1))
    path = export_policy(str(tmp_path / "bc"), net, params, 2, jax.ShapeDtypeStruct((3,), jnp.float32))
    # into a deterministic actor (2 outputs): the same params
    fresh = PolicyNetwork(net, 2).init(jax.random.PRNGKey(1), dummy_obs((3,)))
    loaded = bc.load_actor_params(path, net, 2, fresh)
    for a, b in zip(jax.tree.leaves(loaded), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(a, b)
    # into PPO's mean-and-scale policy (4 outputs): the head's first 2 outputs from the file, the rest fresh
    fresh4 = PolicyNetwork(net, 4).init(jax.random.PRNGKey(1), dummy_obs((3,)))
    loaded4 = bc.load_actor_params(path, net, 4, fresh4)
    head, head4, fresh_head = params["params"]["head"], loaded4["params"]["head"], fresh4["params"]["head"]
    np.testing.assert_array_equal(head4["kernel"][:, :2], head["kernel"])
    np.testing.assert_array_equal(head4["kernel"][:, 2:], fresh_head["kernel"][:, 2:])
    np.testing.assert_array_equal(head4["bias"][2:], fresh_head["bias"][2:])
    # a wider file (PPO's mean and scale) into a deterministic actor: its action outputs
    path4 = export_policy(str(tmp_path / "ppo"), net, loaded4, 2, jax.ShapeDtypeStruct((3,), jnp.float32), 4)
    back = bc.load_actor_params(path4, net, 2, fresh)
    np.testing.assert_array_equal(back["params"]["head"]["kernel"], head["kernel"])
    other = NetworkConfig(hidden=(16,))
    with pytest.raises(PolicyFileError, match=r"network differs .*hidden: file \[32\], run \(16,\)"):
        bc.load_actor_params(
            path, other, 2, PolicyNetwork(other, 2).init(jax.random.PRNGKey(1), dummy_obs((3,)))
        )
    with pytest.raises(ValueError, match="no demonstration step is left to fit"):
        bc.dataset([(_column([0, 1], done_at=[1], won_at=[]), {})])


def test_a_ddpg_run_starts_from_demonstrations_and_a_cloned_actor(arch1, recorded, tmp_path) -> None:
    rows, path = recorded
    net = NetworkConfig(hidden=(16,))
    obs, actions, _ = bc.dataset(demos.load_demos([path]))
    assert len(actions) == int(demos.successful(rows).sum())
    params, _ = bc.fit(bc.BCConfig(steps=5, augment_shift=0, network=net), obs, actions, acting.ObsCodec())
    policy = export_policy(str(tmp_path / "bc"), net, params, 2, acting.example_obs(arch1))
    cfg = DDPGConfig(actor_network=net, init_actor=policy, demos=(path,), replay_size=ENVS * 2 * STEPS)
    learner = Learner.create(arch1, cfg, ENVS)
    fresh = learner.init(jax.random.PRNGKey(0))
    assert int(fresh.buffer.size) == 0
    ts = learner.fresh_start(fresh)
    assert int(ts.buffer.size) == STEPS and int(ts.env_steps) == 0
    np.testing.assert_array_equal(ts.buffer.data.obs[:STEPS], rows.obs)
    for a, b, c in zip(
        jax.tree.leaves(ts.actor_params),
        jax.tree.leaves(ts.target_actor_params),
        jax.tree.leaves(params),
        strict=True,
    ):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, c)
    # DDPGfD's pre-training: gradient steps on the demonstrations before the first env step
    pre = Learner.create(arch1, dataclasses.replace(cfg, pretrain_updates=4, batch_size=16), ENVS)
    pts0 = pre.fresh_start(pre.init(jax.random.PRNGKey(0)))
    assert int(pts0.updates) == 4 and int(pts0.env_steps) == 0
    moved = jax.tree.map(lambda a, b: bool(np.any(a != b)), pts0.critic_params, fresh.critic_params)
    assert all(jax.tree.leaves(moved))
    with pytest.raises(ValueError, match="pretrain_updates trains on the demonstrations"):
        DDPGConfig(pretrain_updates=10)
    with pytest.raises(ValueError, match="init_actor starts the actor's own encoder"):
        DDPGConfig(init_actor=policy, shared_encoder=True)
    # PPO: the clone's outputs are the Gaussian's mean, the scale's outputs stay as a fresh policy's
    from mjxcath.algos import ppo

    pcfg = ppo.PPOConfig(
        policy_network=net, init_actor=policy, normalize_observations=False, num_minibatches=1
    )
    plearner = ppo.Learner.create(arch1, pcfg, ENVS)
    pfresh = plearner.init(jax.random.PRNGKey(0))
    pts = plearner.fresh_start(pfresh)
    head, fresh_head = pts.params.policy["params"]["head"], pfresh.params.policy["params"]["head"]
    np.testing.assert_array_equal(head["kernel"][:, :2], params["params"]["head"]["kernel"])
    np.testing.assert_array_equal(head["bias"][:2], params["params"]["head"]["bias"])
    np.testing.assert_array_equal(head["bias"][2:], fresh_head["bias"][2:])
    np.testing.assert_array_equal(pts.params.policy["params"]["torso"]["dense_0"]["kernel"],
                                  params["params"]["torso"]["dense_0"]["kernel"])  # fmt: skip


def test_ppo_init_actor_needs_raw_observations() -> None:
    from mjxcath.algos.ppo import PPOConfig

    with pytest.raises(ValueError, match="--no-normalize-observations"):
        PPOConfig(init_actor="policy.npz")
    assert PPOConfig(init_actor="policy.npz", normalize_observations=False).init_actor == "policy.npz"


def test_train_refuses_missing_demonstration_and_actor_files(tmp_path, recorded) -> None:
    from mjxcath.cli import train

    rows, path = recorded
    other = str(tmp_path / "other.npz")
    meta = demos.read_meta(path)
    demos.save_demo(other, rows, {**meta, "env": {**meta["env"], "phantom": "arch2"}})
    runs = tmp_path / "runs"
    state = ["ddpg", "--env.obs-type", "state", "--num-envs", "2", "--runs-dir", str(runs)]
    with pytest.raises(SystemExit, match="--demos: the demonstration was recorded on another task .phantom"):
        train.main([*state, "--demos", other])
    with pytest.raises(SystemExit, match="--init-actor .*hidden: file"):
        net = NetworkConfig(hidden=(8,))
        p = PolicyNetwork(net, 2).init(jax.random.PRNGKey(0), dummy_obs((rows.obs.shape[-1],)))
        policy = export_policy(
            str(tmp_path / "p"), net, p, 2, jax.ShapeDtypeStruct(rows.obs.shape[2:], jnp.float32)
        )
        train.main([*state, "--init-actor", policy])
    assert not runs.exists()  # refused before anything was written

    for flags, what in (
        (["--init-actor", str(tmp_path / "none.npz")], "--init-actor .*no such policy file"),
        (["--demos", str(tmp_path / "none")], "--demos .*no such demonstration file or folder"),
    ):
        with pytest.raises(SystemExit) as exc:
            train.main([*state, *flags])
        assert re.search(what, str(exc.value.code))
    assert not runs.exists()


@pytest.mark.slow
def test_record_clone_and_train_from_the_command_line(tmp_path, capsys) -> None:
    from mjxcath.cli import bc as bc_cli
    from mjxcath.cli import demos as demos_cli
    from mjxcath.cli import train

    env = ["--env.phantom", "arch1", "--env.obs-type", "state"]
    demo = str(tmp_path / "d.npz")
    assert demos_cli.main([*env, "--num-envs", "2", "--num-steps", "80", "--out", demo]) == 0
    assert f"wrote {demo}: 160 steps (2 envs x 80)" in capsys.readouterr().out
    out = str(tmp_path / "bc")
    assert bc_cli.main([demo, "--out", out, "--bc.steps", "20", "--bc.network.hidden", "16"]) == 0
    assert "action MSE" in capsys.readouterr().out
    assert json.load(open(f"{out}/config.json"))["bc"]["steps"] == 20
    policy = mjxcath.NumpyPolicy(f"{out}/policy.npz")
    assert policy.meta["env"]["phantom"] == "arch1"
    argv = [
        "ddpg",
        *env,
        "--num-envs",
        "2",
        "--total-steps",
        "40",
        "--eval-episodes",
        "0",
        "--warmup-steps",
        "0",
    ]
    argv += ["--learning-starts", "0", "--actor-network.hidden", "16", "--init-actor", f"{out}/policy.npz"]
    argv += ["--demos", demo, "--runs-dir", str(tmp_path), "--name", "r", "--no-progress-bar"]
    assert train.main(argv) == 0
    assert "NaN" not in capsys.readouterr().out  # no training episode ended: that metric is left out, not NaN
    saved = json.load(open(tmp_path / "r" / "config.json"))["config"]
    assert saved["demos"] == [demo] and saved["init_actor"] == f"{out}/policy.npz"
    # a resume starts from its checkpoint: the files it started from are not needed again
    os.remove(demo)
    os.remove(f"{out}/policy.npz")
    assert train.main(["--resume", str(tmp_path / "r"), "--total-steps", "80", "--no-progress-bar"]) == 0


def test_pixel_demonstrations_are_kept_as_render_states_and_fit_either_replay() -> None:
    from helpers import tiny_env

    env = tiny_env(obs_type="pixels", image_size=32, num_envs=2)
    expert = ScriptedExpert(env, ExpertConfig(tip_link=3))
    rows = demos.record_expert(env, expert.act, expert.init(), jax.random.PRNGKey(0), 2, 4, noise_std=0.5)
    meta = {"env": dataclasses.asdict(env.config), "stored_obs": demos.RENDER_STATE}
    assert rows.obs.dtype == np.float16 and rows.obs.shape[:2] == (4, 2)  # render states, not images
    assert not np.array_equal(rows.action, rows.extras["expert_action"])  # the noise is in the applied action
    net = NetworkConfig(cnn_channels=(4,), cnn_kernels=(3,), cnn_strides=(2,), cnn_dense=8, hidden=(8,))
    small = DDPGConfig(replay_size=64, actor_network=net, critic_network=net)
    compact = Learner.create(env, small, 2)
    got = demos.buffer_rows([(rows, meta)], env, compact.codec, compact.init(jax.random.PRNGKey(0)).buffer)
    np.testing.assert_array_equal(got.obs, rows.obs)
    plain = Learner.create(env, dataclasses.replace(small, replay_compact_pixels=False), 2)
    images = demos.buffer_rows([(rows, meta)], env, plain.codec, plain.init(jax.random.PRNGKey(0)).buffer)
    assert images.obs.shape == (4, 2, 32, 32, 1) and images.obs.dtype == np.uint8
    np.testing.assert_array_equal(images.obs[1, 0], env.render_from_state(jnp.asarray(rows.obs[1, 0])))
    # a recording of images (a keyboard session's) cannot go into a replay of render states
    as_images = demos.rendered(rows, meta, env.render_from_state)
    with pytest.raises(ValueError, match="stores render states .* and a demonstration stores images"):
        demos.buffer_rows(
            [(as_images, {"env": meta["env"]})],
            env,
            compact.codec,
            compact.init(jax.random.PRNGKey(0)).buffer,
        )
