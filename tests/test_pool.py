"""Phantom pools: one model layout for several arches, an env that draws one per episode.

* the pool's scenes share every model field but the wall geoms' poses and sizes; padding is far away;
* a pool env in arch k steps exactly as the env of arch k alone (MuJoCo C), and MuJoCo Warp with the pool's
  batched model fields steps like MuJoCo C;
* per-env targets, lumen, shaping path and image background are those of the env's arch.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import load_script

import mjxcath
from mjxcath.envs.expert import ScriptedExpert
from mjxcath.envs.navigation import NavConfig
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.pool import GEOM_FIELDS, PAD_DEPTH, POOL_VIEW, build_pool, sample_arches
from mjxcath.sim.presets import get_sim_preset

KW = dict(sim="nofluid_stiff", insertion_noise=0.0, obs_type="state")


def keys_for_arches(env, archs, start=0):
    """One reset key per wanted arch: the first keys (counting from ``start``) whose reset draws it."""
    reset = jax.jit(env.reset)
    out, i = [], start
    for a in archs:
        while int(reset(jax.random.PRNGKey(i)).info["arch"]) != a:
            i += 1
        out.append(jax.random.PRNGKey(i))
        i += 1
    return out


def scripted(t):
    """Push, then push while turning: the wire reaches the arch's walls."""
    return np.array([1.0, 0.0 if t < 15 else 0.8], np.float32)


def heads(env, key, steps, batch_keys=None):
    """Heads (steps, 3) of one env (or (steps, E, 3) of a vmapped batch) under the scripted actions."""
    if batch_keys is None:
        reset, step = jax.jit(env.reset), jax.jit(env.step)
        s = reset(key)
    else:
        reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))
        s = reset(jnp.stack(batch_keys))
    out, forces = [], []
    for t in range(steps):
        a = jnp.asarray(scripted(t))
        s = step(s, a if batch_keys is None else jnp.tile(a, (len(batch_keys), 1)))
        out.append(np.asarray(s.info["final_head"]))
        forces.append(np.asarray(s.metrics["wall_force"]))
    return np.array(out), np.array(forces), s


def test_pool_scenes_share_the_layout_but_the_walls():
    cath, phys = get_sim_preset("tiny")
    phantoms = sample_arches(2, seed=3) + [get_phantom("arch1")]
    pool = build_pool(cath, phantoms, phys)
    assert pool.names == ("pool3_0", "pool3_1", "arch1")
    counts = [p.num_wall_geoms for p in phantoms]
    walls = pool.scene.wall_geoms
    assert len(walls) == max(counts)
    for k, sc in enumerate(pool.scenes):
        np.testing.assert_array_equal(sc.wall_geoms, walls)
        # the padding capsules lie at PAD_DEPTH, the real walls near the arch
        z = sc.model.geom_pos[walls, 2]
        assert np.all(np.abs(z[: counts[k]]) < 0.1) and np.all(z[counts[k] :] == PAD_DEPTH)
    other = pool.scene.catheter_geoms  # (the visual mesh geom, which never collides, differs too)
    for f in GEOM_FIELDS:
        v = pool.fields[f]
        assert v.shape[0] == 3
        np.testing.assert_array_equal(v[:, other], np.broadcast_to(v[0, other], v[:, other].shape))
        assert not np.array_equal(v[0, walls], v[1, walls])
    targets = np.stack([sc.model.site_pos[sc.target_sites["bca"]] for sc in pool.scenes])  # the env's targets
    np.testing.assert_allclose(targets[2], get_phantom("arch1").targets["bca"], atol=1e-7)
    assert np.linalg.norm(targets[0] - targets[1]) > 1e-3


def test_sampled_arches_lie_inside_the_pool_view():
    lo, hi = POOL_VIEW
    for p in sample_arches(12, seed=11, types=(1, 2, 3)) + [
        get_phantom(n) for n in ("arch1", "arch2", "arch3")
    ]:
        v = p.visual_vertices
        assert np.all(v.min(axis=0) >= lo) and np.all(v.max(axis=0) <= hi), p.name


def test_pool_env_in_arch_k_steps_as_the_env_of_arch_k():
    """MuJoCo C: the pool env's arch1 / arch2 episodes equal those of the arch1 / arch2 envs bit for bit."""
    pool_env = mjxcath.make("navigate", impl="c", arch_pool_extra=("arch1", "arch2"), **KW)
    keys = keys_for_arches(pool_env, [0, 1])
    for arch, name, key in zip((0, 1), ("arch1", "arch2"), keys, strict=True):
        single = mjxcath.make("navigate", impl="c", phantom=name, **KW)
        hp, fp, sp = heads(pool_env, key, 40)
        hs, fs, ss = heads(single, key, 40)
        assert fs.max() > 0, "the scripted actions must touch the wall"
        np.testing.assert_array_equal(hp, hs)
        np.testing.assert_array_equal(fp, fs)
        np.testing.assert_array_equal(sp.obs, ss.obs)  # the state observation carries this arch's target
        assert int(sp.info["arch"]) == arch and float(sp.metrics["arch"]) == arch
        np.testing.assert_array_equal(sp.reward, ss.reward)  # eq. (1) and the shaping of this arch


def test_the_expert_drives_each_pool_arch_as_on_the_env_of_that_arch():
    """The scripted expert on a pool follows each episode's arch: on the pool env's arch1 / arch2 episodes it
    acts as it does on the arch1 / arch2 envs, step for step, and it reaches both targets."""
    kw = dict(KW, train_episode_steps=None)  # evaluation episodes: ended by the target or 2,000 steps
    pool_env = mjxcath.make("navigate", impl="c", arch_pool_extra=("arch1", "arch2"), **kw)
    pooled = ScriptedExpert(pool_env)
    assert len(pooled.routes) == 2
    keys = keys_for_arches(pool_env, [0, 1])
    for arch, name, key in zip((0, 1), ("arch1", "arch2"), keys, strict=True):
        assert int(jax.jit(pool_env.reset)(key).info["arch"]) == arch
        single = mjxcath.make("navigate", impl="c", phantom=name, **kw)
        own = ScriptedExpert(single)
        runs = []
        for env, expert in ((pool_env, pooled), (single, own)):
            act, step = jax.jit(expert.act), jax.jit(env.step)
            state, memory, actions, won = jax.jit(env.reset)(key), expert.init(), [], False
            for _ in range(600):
                action, memory = act(state, memory)
                state = step(state, action)
                actions.append(np.asarray(action))
                won = won or bool(state.metrics["success"] > 0)
                if bool(state.done > 0):
                    break
            runs.append((np.array(actions), won))
        (a_pool, won_pool), (a_own, won_own) = runs
        np.testing.assert_array_equal(a_pool, a_own)
        assert won_pool and won_own, f"the expert should reach {name}'s BCA within 600 steps"
        # the wrong-branch test reads the episode's arch: arch2's LCCA is a wrong branch on arch2 only
    lcca2 = jnp.asarray(get_phantom("arch2").centerlines["lcca"][-5, :3], jnp.float32)
    assert bool(pooled.in_wrong_branch(lcca2, 1))
    assert bool(
        ScriptedExpert(mjxcath.make("navigate", impl="c", phantom="arch2", **KW)).in_wrong_branch(lcca2)
    )


def test_pool_warp_batched_model_matches_c():
    """MuJoCo Warp with the pool's wall fields batched per env: two envs in two arches, like MuJoCo C."""
    kw = dict(arch_pool=1, arch_pool_seed=5, arch_pool_extra=("arch2",), num_envs=2, **KW)
    c_env = mjxcath.make("navigate", impl="c", **kw)
    keys = keys_for_arches(c_env, [0, 1])
    hc, fc, sc = heads(c_env, None, 30, batch_keys=keys)
    w_env = mjxcath.make("navigate", impl="warp", **kw)
    hw, fw, sw = heads(w_env, None, 30, batch_keys=keys)
    np.testing.assert_array_equal(sc.info["arch"], [0, 1])
    np.testing.assert_array_equal(sw.info["arch"], [0, 1])
    assert fc[:, 0].max() > 0 and fc[:, 1].max() > 0, "both envs must touch their arch's wall"
    err = np.linalg.norm(hc - hw, axis=-1)
    assert err.max() < 2e-4, f"head: C vs Warp differ by up to {err.max():.2e} m"
    # the two arches differ: the same actions take the heads to different places
    assert np.linalg.norm(hc[-1, 0] - hc[-1, 1]) > 1e-3


def test_pool_pixels_show_the_envs_arch():
    env = mjxcath.make(
        "navigate", impl="c", sim="tiny", arch_pool=2, arch_pool_seed=1, obs_type="pixels", image_size=64
    )
    keys = keys_for_arches(env, [0, 1])
    s = jax.jit(jax.vmap(env.reset))(jnp.stack(keys))
    r = env.top_view_renderer()
    for k in (0, 1):
        bg = r.background_of(
            env.pool.scenes[k].phantom.visual_vertices, env.pool.scenes[k].phantom.visual_faces
        )
        img = np.asarray(s.obs["pixels"][k, :, :, 0], float)
        wire = np.asarray(r.coverage(s.info["render_state"][k, 0])) > 0.01
        np.testing.assert_allclose(img[~wire], np.round(bg[~wire]), atol=1)
    assert np.mean(np.asarray(s.obs["pixels"][0]) != np.asarray(s.obs["pixels"][1])) > 0.02


def test_pool_outside_lumen_and_shaping_are_per_arch():
    env = mjxcath.make("navigate", impl="c", sim="tiny", arch_pool_extra=("arch1", "arch2"), obs_type="state")
    a1, a2 = get_phantom("arch1"), get_phantom("arch2")
    t1 = jnp.asarray(a1.targets["bca"], jnp.float32)
    t2 = jnp.asarray(a2.targets["bca"], jnp.float32)
    assert float(env._geodesic(t1, jnp.int32(0))) < 1e-3
    assert float(env._geodesic(t2, jnp.int32(1))) < 1e-3
    assert float(env._geodesic(t2, jnp.int32(0))) > 1e-3
    # a point in arch1's BCA that arch2's lumen does not hold, and the other way round
    for p, inside, outside in ((t1, 0, 1), (t2, 1, 0)):
        assert not bool(env.outside_lumen(p, jnp.int32(inside)))
        if bool(env.outside_lumen(p, jnp.int32(outside))):
            return
    pytest.fail("the two arches' lumens hold the same targets: pick arches that differ")


def test_pool_config_errors():
    with pytest.raises(ValueError, match="pool_view applies to a phantom pool"):
        NavConfig(pool_view="arch1")
    with pytest.raises(ValueError, match="arch_pool_types"):
        NavConfig(arch_pool=2, arch_pool_types=(4,))
    with pytest.raises(ValueError, match="arch_pool must be >= 0"):
        NavConfig(arch_pool=-1)
    cath, phys = get_sim_preset("tiny")
    tube = get_phantom("tube")
    with pytest.raises(ValueError, match="share the insertion point"):
        build_pool(cath, [get_phantom("arch1"), dataclasses.replace(tube, name="t")], phys)


def test_pool_view_of_a_phantom_frames_it_as_its_own_env():
    own = mjxcath.make("navigate", impl="c", sim="tiny", phantom="arch1", obs_type="pixels", image_size=64)
    pooled = mjxcath.make(
        "navigate",
        impl="c",
        sim="tiny",
        arch_pool_extra=("arch1",),
        pool_view="arch1",
        obs_type="pixels",
        image_size=64,
    )
    key = jax.random.PRNGKey(0)
    np.testing.assert_array_equal(
        jax.jit(own.reset)(key).obs["pixels"], jax.jit(pooled.reset)(key).obs["pixels"]
    )


def test_summarize_by_arch_and_episode_arch():
    from mjxcath.eval.metrics import summarize

    ep = {
        "success": np.array([1.0, 0.0, 1.0, 1.0, 0.0]),
        "arch": np.array([0.0, 0.0, 2.0, 2.0, 2.0]),
    }
    s = summarize(ep)
    assert s["by_arch"] == {
        0: {"episodes": 2, "success_rate": 50.0},
        2: {"episodes": 3, "success_rate": pytest.approx(200.0 / 3)},
    }
    assert "by_arch" not in summarize({"success": np.ones(3)})


def test_generalisation_suites():
    import argparse

    gen = load_script("generalisation")
    args = argparse.Namespace(heldout=20, heldout_seed=1000, types=[1, 2], named=["arch1", "arch2"])
    single = gen.suites({"phantom": "arch1", "arch_pool": 0, "arch_pool_extra": []}, args)
    assert sorted(single) == ["heldout", "named"]  # a single-arch run has no training pool
    assert single["heldout"][-2:] == ["--env.pool-view", "arch1"]  # seen at the scale it was trained at
    assert "--env.arch-pool-extra" in single["heldout"]  # cleared
    pooled = gen.suites({"phantom": "arch1", "arch_pool": 32, "arch_pool_extra": []}, args)
    assert sorted(pooled) == ["heldout", "named", "training"] and "--env.pool-view" not in pooled["heldout"]
    assert pooled["named"] == ["--env.arch-pool", "0", "--env.arch-pool-extra", "arch1", "arch2"]
    # every suite's flags parse as the evaluation's env options
    from mjxcath.cli.train import parse

    for flags in (*single.values(), *pooled.values()):
        parse(["ddpg", *flags])
    res = {
        "arches": ["a", "b"],
        "summary": {"by_arch": {"1": {"success_rate": 50.0}, "0": {"success_rate": 100.0}}},
    }
    assert gen.rates(res) == {"b": 50.0, "a": 100.0}


def test_generalisation_reads_a_training_run_and_a_behaviour_clone(tmp_path):
    import json

    from mjxcath.policy_file import write_policy

    gen = load_script("generalisation")
    env = {"phantom": "arch2", "arch_pool": 0, "arch_pool_extra": []}
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"algo": "ddpg", "env": env}))
    assert gen.run_env(str(run)) == (str(run), env)  # mjxcath-eval reads the run directory
    clone = tmp_path / "bc"
    clone.mkdir()
    (clone / "config.json").write_text(json.dumps({"bc": {}, "demos": ["d.npz"]}))  # train_bc.py's: no env
    meta = {"env": env, "network": {}, "action_size": 2, "output_size": 2, "obs_spec": {}}
    write_policy(str(clone / "policy.npz"), meta, {"w": np.zeros(2, np.float32)})
    assert gen.run_env(str(clone)) == (str(clone / "policy.npz"), env)  # ... and the clone's policy file
    (clone / "policy.npz").unlink()
    with pytest.raises(SystemExit, match="records no env: expected a run directory of mjxcath-train"):
        gen.run_env(str(clone))


def test_generalisation_adds_the_experts_rows(tmp_path):
    import argparse
    import json

    gen = load_script("generalisation")
    rates = {"pool7_0": 100.0, "pool7_1": 50.0, "arch1": 100.0, "arch2": 80.0, "pool7_2": 0.0}
    reach = {
        "command": "python scripts/expert_reach.py --seed 7",
        "args": {"episodes": 10},
        "arches": [{"arch": k, "success_rate": v} for k, v in rates.items()],
    }
    (tmp_path / "reach.json").write_text(json.dumps(reach))
    args = argparse.Namespace(
        reach=str(tmp_path / "reach.json"), heldout=2, heldout_seed=7, named=["arch1", "arch2"]
    )
    held, named = gen.reach_rows(args)
    assert held["suite"] == "heldout" and held["by_arch"] == {"pool7_0": 100.0, "pool7_1": 50.0}
    assert held["success_rate"] == 75.0 and held["episodes"] == 20  # pool7_2 is not in a 2-arch suite
    assert named["by_arch"] == {"arch1": 100.0, "arch2": 80.0} and named["success_rate"] == 90.0
    assert "| scripted expert | - | heldout | 20 | 75 | 75 / 50 / 25 | 1 of 2 drawn |" in gen.table([held])
    args.heldout = 4
    with pytest.raises(SystemExit, match=r"no arches \['pool7_3'\] of the heldout suite"):
        gen.reach_rows(args)
    # --rows merges earlier calls' rows without evaluating: the table and the per-arch figure
    (tmp_path / "a.json").write_text(json.dumps([held, named, held]))  # a row met twice is kept once
    assert gen.main(["--rows", str(tmp_path / "a.json"), "--out", str(tmp_path / "m")]) == 0
    md = (tmp_path / "m" / "generalisation.md").read_text()
    assert md.count("| scripted expert |") == 2 and (tmp_path / "m" / "generalisation.png").stat().st_size > 0
    # one legend entry (colour, bar slot) per policy across the panels, whatever order each suite's rows come in
    pol = {"run": "p", "trained_on": "arch1", "by_arch": {}}
    order = [
        {**pol, "suite": "heldout", "success_rate": 40.0},
        named,
        {**pol, "suite": "named", "success_rate": 50.0},
    ]
    entries = gen.legend_entries(order)
    assert list(entries) == [("p", "arch1"), ("scripted expert", "-")]
    assert entries[("p", "arch1")] == "p (arch1): 40 % heldout, 50 % named"
    with pytest.raises(SystemExit, match="give run directories, --rows files, or both"):
        gen.main(["--out", str(tmp_path / "m")])


def test_expert_reach_counts_each_envs_first_episode():
    reach = load_script("expert_reach")

    class Held:
        """Pushes or pulls, as the first observation's rotation says, and holds it: some envs reach the target
        (within a wide ``delta``) and some never do."""

        def init(self):
            return jnp.zeros(())

        def act(self, state, memory):
            d = jnp.where(memory == 0, jnp.where(state.obs[1] > 0, 1.0, -1.0), memory)
            return jnp.array([d, 1.0]), d

    env = mjxcath.make(
        "navigate",
        phantom="arch1",
        sim="tiny",
        obs_type="state",
        num_envs=4,
        max_episode_steps=40,
        delta=0.07,
    )
    key = jax.random.PRNGKey(4)
    won, steps = reach.first_episodes(env, Held(), key, 4, 40, chunk=7)
    assert won.any() and not won.all()
    # the same episodes stepped by hand: success and length of each env's first episode
    from mjxcath.algos.acting import batched_reset, batched_step

    expert = Held()
    s, memory = batched_reset(env, key, 4), jnp.zeros(4)
    ended, ok, n = np.zeros(4, bool), np.zeros(4, bool), np.zeros(4, int)
    for _ in range(42):
        action, memory = jax.vmap(expert.act)(s, memory)
        s = batched_step(env, s, action)
        live = ~ended
        ok |= live & (np.asarray(s.metrics["success"]) > 0)
        n += live
        ended |= np.asarray(s.done) > 0
    assert ended.all() and (n <= 40).all()
    np.testing.assert_array_equal(won, ok)
    np.testing.assert_array_equal(steps, n)
    md = reach.table(
        [{"arch": "a", "type": 1, "success_rate": 50.0, "time_to_target_s": 1.25, "wall_s": 3.0}], 2
    )
    assert "| a | 1 | 50 | 1.25 | 3 |" in md and "1 reached at least once, 0 at >= 90 %" in md


def test_training_and_evaluation_logs_leave_the_arch_label_out():
    """A pool's arch index labels an episode: the logs average the metrics, not the label."""
    from mjxcath.algos.acting import batched_reset, init_episode_stats, summarize_episode_stats
    from mjxcath.algos.evaluation import make_evaluator

    env = mjxcath.make("navigate", impl="c", sim="tiny", arch_pool_extra=("arch1", "arch2"), obs_type="state")
    state = batched_reset(env, jax.random.PRNGKey(0), 2)
    assert "arch" in state.metrics
    logged = summarize_episode_stats(init_episode_stats(state))
    assert "train/distance" in logged and not any("arch" in k for k in logged)
    out = make_evaluator(env, lambda p, obs: jnp.zeros((obs.shape[0], 2)), 2, 3)(None, jax.random.PRNGKey(1))
    assert "eval/distance" in out and not any("arch" in k for k in out)


def test_media_of_a_pool_episode_draws_its_own_arch():
    """The 3-D pictures of an evaluation on a pool use the model of the episode's arch, not the pool's first."""
    from mjxcath.cli.eval_output import episode_scene

    env = mjxcath.make("navigate", impl="c", sim="tiny", arch_pool_extra=("arch1", "arch2"), obs_type="state")
    ep = {"arch": np.array([1.0, 0.0])}
    assert episode_scene(env, ep, 0) is env.pool.scenes[1] and episode_scene(env, ep, 1) is env.pool.scenes[0]
    assert episode_scene(env, ep, 0).phantom.name == "arch2"
    from mjxcath.sim.pool import unpadded_walls

    # the walls without the padding capsules: as many as the phantom's own, the padded arch's fewer than its scene's
    sizes = [len(get_phantom(n).walls[0]) for n in ("arch1", "arch2")]
    walls = [unpadded_walls(s) for s in env.pool.scenes]
    assert [len(w) for w in walls] == sizes and sizes[0] != sizes[1]
    assert all(len(s.wall_geoms) == max(sizes) for s in env.pool.scenes)
    assert all((s.model.geom_pos[w, 2] > -1).all() for s, w in zip(env.pool.scenes, walls, strict=True))
    single = mjxcath.make("navigate", impl="c", sim="tiny", obs_type="state")
    assert episode_scene(single, {}, 0) is single.scene


def test_reset_on_a_given_arch_and_evaluations_that_cover_the_pool_in_turn():
    """``reset(key, arch=k)`` is the reset that drew arch k (same wire, same target, same physics); an evaluation
    rollout on a pool runs episode i on arch i mod K unless told to draw the arches at random."""
    from mjxcath.eval.rollout import RolloutConfig, rollout

    env = mjxcath.make("navigate", impl="c", sim="tiny", arch_pool_extra=("arch1", "arch2"), obs_type="state")
    reset = jax.jit(env.reset)
    for k, key in zip((0, 1), keys_for_arches(env, [0, 1]), strict=True):
        drawn, given = reset(key), jax.jit(env.reset)(key, k)
        assert int(given.info["arch"]) == k
        np.testing.assert_array_equal(given.obs, drawn.obs)  # the state obs carries the arch's target
        np.testing.assert_array_equal(given.data.qpos, drawn.data.qpos)
    # the other arch from the same key: the same wire, the other arch's target
    key0 = keys_for_arches(env, [0])[0]
    other, own = env.reset(key0, 1), env.reset(key0)
    assert int(other.info["arch"]) == 1 and int(own.info["arch"]) == 0
    np.testing.assert_array_equal(other.data.qpos, own.data.qpos)
    assert float(other.metrics["distance"]) != float(own.metrics["distance"])

    def run(**kw):
        cfg = RolloutConfig(num_episodes=5, max_steps=2, chunk=2, **kw)
        traj = rollout(env, lambda p, obs, k: jnp.zeros((obs.shape[0], 2)), None, cfg)
        return np.asarray(traj.metrics["arch"][:, 0])

    np.testing.assert_array_equal(run(), [0, 1, 0, 1, 0])
    np.testing.assert_array_equal(run(repeats=2), [0, 1, 0, 1, 0] * 2)  # every policy from the same states
    keys = jax.random.split(jax.random.PRNGKey(0), 5)
    drawn = [int(reset(k).info["arch"]) for k in keys]
    np.testing.assert_array_equal(run(arches_in_turn=False), drawn)
    single = mjxcath.make("navigate", impl="c", sim="tiny", obs_type="state")
    with pytest.raises(ValueError, match="needs a phantom pool"):
        single.reset(jax.random.PRNGKey(0), 0)
    with pytest.raises(ValueError, match="arches 0..1"):
        env.reset(jax.random.PRNGKey(0), 2)
