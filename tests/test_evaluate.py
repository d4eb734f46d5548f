"""Evaluation tools and scripts: metrics on hand-made trajectories, policy loading, end-to-end script runs."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxcath.algos.export import export_policy
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork
from mjxcath.cli import evaluate
from mjxcath.cli.runs import by_step, read_progress
from mjxcath.envs import NavConfig
from mjxcath.eval import (
    Trajectory,
    active_mask,
    episode_metrics,
    load_policy,
    markdown_table,
    obs_type_of,
    strip_indices,
    summarize,
)
from mjxcath.numpy_policy import NumpyPolicy

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))  # plot_training, table3, ...

DT = 0.012
SMALL_NET = NetworkConfig(cnn_channels=(4, 4, 4), cnn_dense=8, hidden=(8,))


def _synthetic() -> Trajectory:
    """Two episodes, four steps. Episode 0 succeeds at step 2 (then the env reset); episode 1 never ends."""
    z = np.zeros((2, 4))
    done = np.array([[0, 0, 1, 0], [0, 0, 0, 0]], float)
    metrics = {
        "success": np.array([[0, 0, 1, 0], [0, 0, 0, 0]], float),
        "wall_force": np.array([[2.0, 4.0, 6.0, 100.0], [0.0, 0.0, 0.0, 0.0]]),
        "num_contacts": np.array([[1.0, 0.0, 3.0, 50.0], [0.0, 0.0, 0.0, 0.0]]),
        "max_contact_force": np.array([[1.0, 5.0, 2.0, 99.0], [0.5, 0.25, 0.0, 0.0]]),
        "force_proxy": np.array([[1.0, 2.0, 3.0, 50.0], [1.0, 1.0, 1.0, 1.0]]),
        "distance": np.array([[0.05, 0.02, 0.007, 0.3], [0.3, 0.2, 0.25, 0.1]]),
        "contact_overflow": z,
        "diverged": z,
    }
    head = np.array(
        [
            [[1, 0, 0], [1, 2, 0], [5, 5, 5], [9, 9, 9]],  # step 2 is terminal: [5, 5, 5] is the reset state
            [[0, 0, 1], [0, 0, 1], [0, 3, 1], [0, 3, 5]],
        ],
        float,
    )
    reward = np.array([[-0.05, -0.02, 10.0, -0.3], [-0.3, -0.2, -0.25, -0.1]])
    return Trajectory(reward=reward, done=done, metrics=metrics, head=head, head0=np.zeros((2, 3)))


def test_active_mask_includes_terminal_step():
    done = np.array([[0, 1, 0, 1], [1, 0, 0, 0], [0, 0, 0, 0]], float)
    expect = np.array([[1, 1, 0, 0], [1, 0, 0, 0], [1, 1, 1, 1]], bool)
    np.testing.assert_array_equal(active_mask(done), expect)


def test_episode_metrics_hand_computed():
    ep = episode_metrics(_synthetic(), DT)
    np.testing.assert_allclose(ep["length"], [3, 4])
    np.testing.assert_allclose(ep["reward"], [-0.05 - 0.02 + 10.0, -0.85])
    np.testing.assert_array_equal(ep["success"], [1, 0])
    np.testing.assert_array_equal(ep["ended"], [1, 0])
    assert ep["time_to_target"][0] == pytest.approx(3 * DT) and math.isnan(ep["time_to_target"][1])
    np.testing.assert_allclose(ep["path_length"], [1 + 2, 1 + 0 + 3 + 4])  # terminal (reset) segment excluded
    # with the pre-reset head of the terminal step recorded (env info["final_head"]) its segment counts
    final = episode_metrics(dataclasses.replace(_synthetic(), head_final=True), DT)
    np.testing.assert_allclose(final["path_length"], [1 + 2 + np.linalg.norm([4, 3, 5]), 1 + 0 + 3 + 4])
    np.testing.assert_allclose(ep["wall_force"], [4.0, 0.0])
    assert ep["force_per_contact"][0] == pytest.approx(
        (2 / 1 + 6 / 3) / 2
    )  # the contact-free step is skipped
    assert math.isnan(ep["force_per_contact"][1])
    np.testing.assert_allclose(ep["max_force"], [5.0, 0.5])  # step 3 of episode 0 is after the episode
    np.testing.assert_allclose(ep["force_proxy"], [2.0, 1.0])
    np.testing.assert_allclose(ep["final_distance"], [0.007, 0.1])
    np.testing.assert_allclose(ep["min_distance"], [0.007, 0.1])
    assert "action0_mean" not in ep  # no actions recorded
    # actions (E, T, A): means over the episode's steps only (step 3 of episode 0 is after its end)
    acts = np.array([[[1, -1], [0.5, -1], [0, 1], [-1, 1]], [[-1, 0], [-1, 0], [1, 0], [0.2, 0.5]]], float)
    ep_a = episode_metrics(dataclasses.replace(_synthetic(), actions=acts), DT)
    np.testing.assert_allclose(ep_a["action0_mean"], [0.5, -0.2])
    np.testing.assert_allclose(ep_a["action1_mean"], [-1 / 3, 0.125])
    np.testing.assert_allclose(ep_a["action0_abs"], [0.5, 0.8])
    np.testing.assert_allclose(ep_a["action1_abs"], [1.0, 0.125])

    s = summarize(ep)
    assert s["success_rate"] == 50.0 and s["episodes"] == 2
    assert s["time_to_target"] == {"mean": pytest.approx(3 * DT), "std": 0.0, "n": 1}  # successes only
    assert s["path_length"]["mean"] == pytest.approx(5.5) and s["path_length"]["std"] == pytest.approx(2.5)
    assert s["force_per_contact"]["n"] == 1
    table = markdown_table([("I", "DDPG", s)])
    assert table.splitlines()[0].startswith("| arch | algo |") and "| I | DDPG | 2 |" in table
    assert "| 50 |" in table


def test_strip_indices():
    np.testing.assert_array_equal(strip_indices(11, 6), [0, 2, 4, 6, 8, 10])
    np.testing.assert_array_equal(strip_indices(3, 6), [0, 1, 2])


def _write_policy(path: str, obs: np.ndarray) -> None:
    params = PolicyNetwork(SMALL_NET, 2).init(jax.random.PRNGKey(1), obs[None])
    export_policy(path, SMALL_NET, params, 2, obs)


def test_load_policy_matches_numpy_policy(tmp_path):
    obs = np.random.default_rng(0).integers(0, 255, (3, 64, 64, 1), dtype=np.uint8)
    _write_policy(str(tmp_path / "policy.npz"), obs[0])
    apply, params, meta = load_policy(str(tmp_path / "policy.npz"))
    got = np.asarray(apply(params, obs))
    want = NumpyPolicy(str(tmp_path / "policy.npz"))(obs)
    assert got.shape == (3, 2) and meta["action_size"] == 2
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_sampled_policy_draws_like_brax_tanh_normal(tmp_path):
    """``mode="sampled"`` draws PPO's training distribution: brax's NormalTanhDistribution with the same key; the
    deterministic mode is its ``tanh(loc)``; a deterministic actor (DDPG's export) has nothing to sample."""
    from brax.training.distribution import NormalTanhDistribution

    from mjxcath.eval import has_distribution, read_meta, sample_tanh_normal

    logits = jax.random.normal(jax.random.PRNGKey(3), (5, 4)) * 2.0
    key = jax.random.PRNGKey(4)
    want = NormalTanhDistribution(event_size=2).sample(logits, key)
    np.testing.assert_allclose(sample_tanh_normal(logits, 2, key), want, atol=1e-6)

    obs = np.random.default_rng(0).integers(0, 255, (3, 64, 64, 1), dtype=np.uint8)
    params = PolicyNetwork(SMALL_NET, 4).init(jax.random.PRNGKey(1), obs[:1])
    path = str(tmp_path / "ppo.npz")
    export_policy(path, SMALL_NET, params, 2, obs[0], output_size=4)
    assert has_distribution(read_meta(path))
    out = PolicyNetwork(SMALL_NET, 4).apply(params, obs)
    det, p, _ = load_policy(path)
    smp, _, _ = load_policy(path, "sampled")
    np.testing.assert_allclose(det(p, obs), np.tanh(out[:, :2]), atol=1e-5)
    got = smp(p, obs, key)
    np.testing.assert_allclose(got, NormalTanhDistribution(event_size=2).sample(out, key), atol=1e-5)
    assert not np.allclose(got, det(p, obs), atol=1e-3)  # std >= 1e-3 + softplus: the draws move the action
    assert not np.allclose(got, smp(p, obs, jax.random.PRNGKey(5)))  # and depend on the key
    with pytest.raises(ValueError, match="needs a PRNG key"):
        smp(p, obs)

    _write_policy(str(tmp_path / "ddpg.npz"), obs[0])
    assert not has_distribution(read_meta(str(tmp_path / "ddpg.npz")))
    with pytest.raises(ValueError, match="no action distribution"):
        load_policy(str(tmp_path / "ddpg.npz"), "sampled")
    with pytest.raises(ValueError, match="mode must be one of"):
        load_policy(path, "mean")


def _tiny_run(root, name: str, init_seed: int, steps: int = 6, algo: str = "ddpg") -> str:
    """A run directory on the tiny catheter with a random policy (params from ``init_seed``); ``algo="ppo"``:
    a policy with an action distribution (output ``[loc, std_raw]``, 2 x 2 wide), as PPO exports it."""
    run = root / name
    run.mkdir(parents=True)
    nav = _tiny_nav(max_episode_steps=steps)
    record = {
        "algo": algo,
        "config": {},
        "loop": {"seed": init_seed},
        "env": dataclasses.asdict(nav),
        "probe": None,
    }
    (run / "config.json").write_text(json.dumps(record))
    obs = np.zeros((64, 64, 1), np.uint8)
    width = 4 if algo == "ppo" else 2
    params = PolicyNetwork(SMALL_NET, width).init(jax.random.PRNGKey(init_seed), obs[None])
    export_policy(str(run / "policy.npz"), SMALL_NET, params, 2, obs, output_size=width)
    return str(run)


def _tiny_nav(**kw: Any) -> NavConfig:
    """The tiny catheter in the test tube from 64 x 64 pixels (MuJoCo C)."""
    base = dict(phantom="tube", target="branch", obs_type="pixels", sim="tiny", impl="c", proprio=False)
    return NavConfig(**{**base, "image_size": 64, **kw})


def test_evaluate_script_end_to_end(tmp_path):
    """A random policy on the tiny catheter: every episode runs its 5 steps; JSON, Markdown and pictures."""
    run = _tiny_run(tmp_path, "run", 1, steps=5)
    out = tmp_path / "eval"
    media = tmp_path / "img" / "tiny"
    assert evaluate.main([run, "--episodes", "2", "--out", str(out), "--media", str(media)]) == 0
    res = json.loads((tmp_path / "eval.json").read_text())
    assert res["episodes"] == 2 and res["max_steps"] == 5 and res["impl"] == "c"
    assert res["per_episode"]["length"] == [5, 5] and res["summary"]["success_rate"] == 0.0
    assert res["summary"]["time_to_target"]["mean"] is None  # no success: no time to target
    assert all(p > 0 for p in res["per_episode"]["path_length"])
    r = res["per_episode"]["reward"]
    d = res["summary"]["final_distance"]["mean"]
    assert -5 * 1.0 < r[0] < 0 and d > 0  # -distance per step
    md = (tmp_path / "eval.md").read_text()
    assert "| tube | DDPG | 2 |" in md and "mjxcath-eval" in md
    assert res["env"]["max_episode_steps"] == 5 and res["env_label"]["sim"] == "tiny"  # the run's own env
    assert os.path.exists(f"{media}_failure_strip.png") and os.path.exists(f"{media}_failure.gif")
    assert not os.path.exists(f"{media}_success_strip.png")


def _fake_run(root, name: str, algo: str, seed: int, rows: list[dict[str, float]]) -> str:
    d = root / name
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"algo": algo, "config": {"seed": seed, "lr": 1e-3}}))
    (d / "run_args.json").write_text(json.dumps({"env": "navigate", "phantom": "arch1", "env_kw": {}}))
    keys = ["step", "train/episode_reward", "eval/success_rate"]
    with open(d / "progress.csv", "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    return str(d)


def test_plot_training_groups_seeds(tmp_path):
    import plot_training as pt

    nan = float("nan")
    a = _fake_run(tmp_path, "ddpg_s0", "ddpg", 0, [
        {"step": 0, "train/episode_reward": -10}, {"step": 10, "train/episode_reward": nan},
        {"step": 20, "train/episode_reward": -6, "eval/success_rate": 0.5}, {"step": 20, "train/episode_reward": -4},
    ])  # fmt: skip
    b = _fake_run(tmp_path, "ddpg_s1", "ddpg", 1, [
        {"step": 0, "train/episode_reward": -20}, {"step": 20, "train/episode_reward": 0, "eval/success_rate": 1.0},
    ])  # fmt: skip
    c = _fake_run(tmp_path, "ppo_s0", "ppo", 0, [{"step": 0, "train/episode_reward": -30}])

    steps, vals = pt.read_curve(os.path.join(a, "progress.csv"), pt.REWARD_KEY)
    np.testing.assert_allclose(steps, [0, 20])  # the NaN row dropped, the repeated step's last row kept
    np.testing.assert_allclose(vals, [-10, -4])
    groups = pt.group_runs([a, b, c])["arch1"]
    assert sorted(len(g) for g in groups.values()) == [1, 2]  # the two DDPG seeds are one curve
    curves = [pt.read_curve(os.path.join(r, "progress.csv"), pt.REWARD_KEY) for r in (a, b)]
    agg = pt.aggregate(curves, num=3)  # as many steps as num: the runs' own steps
    np.testing.assert_allclose(agg["step"], [0, 20])
    np.testing.assert_allclose(agg["mean"], [-15, -2])
    agg = pt.aggregate(
        curves + [(np.array([0.0, 5, 15, 20]), np.array([0.0, 0, 0, 0]))], num=3
    )  # more: a grid
    np.testing.assert_allclose(agg["step"], [0, 10, 20])
    np.testing.assert_allclose(agg["mean"], [-10, (-7 - 10 + 0) / 3, -4 / 3])
    np.testing.assert_allclose(agg["lo"], [-20, -10, -4])
    # a seed stopped earlier by its wall-clock allowance is still the same curve
    for run, loop in ((a, {"seed": 0}), (b, {"seed": 1, "time_limit_s": 290.0})):
        with open(os.path.join(run, "config.json")) as f:
            cfg = json.load(f)
        with open(os.path.join(run, "config.json"), "w") as f:
            json.dump({**cfg, "config": {"lr": 1e-3}, "loop": loop}, f)
    assert sorted(len(g) for g in pt.group_runs([a, b, c])["arch1"].values()) == [1, 2]
    assert [pt.steps_label(x) for x in (0, 500, 2e5, 1.5e6)] == ["0", "500", "200k", "1.5M"]
    out = tmp_path / "curves.png"
    assert pt.main([a, b, c, "--out", str(out)]) == 0
    import imageio.v3 as iio

    img = iio.imread(out)
    assert img.ndim == 3 and img.shape[0] > 100


def test_progress_rows_by_step_keep_the_last_finite_row_of_each_step(tmp_path):
    """The one progress.csv reader behind table3, plot_training, time_to_success and mjxcath-eval's training row."""
    (tmp_path / "progress.csv").write_text(
        "step,time,eval/success_rate\n"
        "10,1.0,\n20,2.0,0.25\n30,3.0,nan\n20,2.5,0.5\n40,4.0,1.0\n"  # step 20 again: a resumed run
    )
    rows = read_progress(str(tmp_path))  # a run directory or the file itself
    assert rows == read_progress(str(tmp_path / "progress.csv")) and len(rows) == 5
    assert [(r["step"], r["time"]) for r in by_step(rows)] == [("20", "2.5"), ("40", "4.0")]
    assert [r["step"] for r in by_step(rows, "time")] == ["10", "20", "30", "40"]
    assert by_step(rows, "train/episode_reward") == []  # a column the file lacks


def test_table3_final_eval_mean_std_over_seeds(tmp_path):
    import table3

    a = _fake_run(tmp_path, "ddpg_s0", "ddpg", 0, [
        {"step": 10, "eval/success_rate": 0.1}, {"step": 20, "train/episode_reward": -4},
        {"step": 30, "eval/success_rate": 0.5}, {"step": 40, "train/episode_reward": -1},
    ])  # fmt: skip
    b = _fake_run(tmp_path, "ddpg_s1", "ddpg", 1, [{"step": 30, "eval/success_rate": 1.0}])
    c = _fake_run(
        tmp_path, "ppo_s0", "ppo", 0, [{"step": 30, "train/episode_reward": -3}]
    )  # no eval: skipped
    rows_a = read_progress(a)
    assert table3.final_eval(rows_a)["eval/success_rate"] == 0.5  # the last eval row
    runs = [table3.read_run(d) for d in (a, b)]
    md, rows = table3.table(runs)
    (row,) = rows
    assert row["algo"] == "ddpg" and row["seeds"] == [0, 1]
    np.testing.assert_allclose([row["success %"]["mean"], row["success %"]["std"]], [75.0, 25.0])
    assert row["reward"]["n"] == 0 and "75.0 ± 25.0" in md
    md1, _ = table3.table([table3.read_run(a)])  # one seed, no per-episode std logged: the value alone
    assert "| 50.0 |" in md1
    out = str(tmp_path / "t3")
    assert table3.main([a, b, c, "--out", out]) == 0
    assert json.load(open(out + ".json"))["rows"][0]["seeds"] == [0, 1]


def _batch_of_sources(tmp_path) -> tuple[str, str, str, dict[str, Any]]:
    """One mjxcath-eval call over a DDPG-style run and a PPO-style run with ``--policy-mode both``: its outputs."""
    a = _tiny_run(tmp_path, "run_a", 1)  # DDPG-style: deterministic only
    b = _tiny_run(tmp_path, "run_b", 7, algo="ppo")
    out = str(tmp_path / "both")
    assert evaluate.main([a, b, "--episodes", "2", "--out", out, "--policy-mode", "both"]) == 0
    bat = {n: json.load(open(f"{out}_{n}.json")) for n in ("run_a", "run_b", "run_b_sampled")}
    return a, b, out, bat


def test_evaluate_several_sources_in_one_batch(tmp_path):
    """``--policy-mode both`` over a deterministic actor (DDPG-style) and a PPO-style policy: one batch, one
    output per source and a sampled copy of the PPO source only, each slice acting on its own (its equality with
    separate evaluations: the slow test below; at rollout level: the MuJoCo Warp batching test)."""
    a, b, out, bat = _batch_of_sources(tmp_path)
    assert not os.path.exists(f"{out}_run_a_sampled.json")
    assert bat["run_a"]["batch"] == 6 and bat["run_a"]["batched_with"] == [a, b, b + " (sampled)"]
    assert bat["run_a"]["policy_mode"] == "deterministic" and bat["run_b_sampled"]["policy_mode"] == "sampled"
    assert "sampled policy" in " ".join(bat["run_b_sampled"]["notes"])
    fd = {n: bat[n]["per_episode"]["final_distance"] for n in bat}
    assert not np.allclose(fd["run_a"], fd["run_b"]) and not np.allclose(fd["run_b"], fd["run_b_sampled"])
    for n in bat:  # the applied actions' per-episode means reach the JSON
        assert {"action0_mean", "action1_mean", "action0_abs", "action1_abs"} <= set(bat[n]["summary"])
        assert len(bat[n]["per_episode"]["action1_abs"]) == 2
    md = open(out + ".md").read()
    assert "| tube | DDPG | 2 |" in md and "| tube | PPO (sampled) | 2 |" in md and "crossed the wall %" in md


@pytest.mark.slow
def test_evaluate_several_sources_in_one_batch_equal_separate_runs(tmp_path):
    """Policies in one batch give each policy exactly its separate evaluation's episodes: a deterministic actor
    (DDPG-style) and, with ``--policy-mode both``, a PPO-style policy's deterministic and sampled copies (the
    sampled copy equals the sampled policy evaluated alone: one noise stream per step, shared by the copies; the
    deterministic actor gets no sampled copy). Three evaluate.py calls: each compiles its own program (~4 min on
    2 CPU cores, hence slow)."""
    a, b, out, bat = _batch_of_sources(tmp_path)
    assert evaluate.main([a, "--episodes", "2"]) == 0  # default output: RUN/eval.json
    assert evaluate.main([b, "--episodes", "2", "--policy-mode", "sampled"]) == 0  # RUN/eval_sampled.json
    assert not os.path.exists(os.path.join(b, "eval.json"))
    sep = {
        "run_a": json.load(open(os.path.join(a, "eval.json"))),
        "run_b_sampled": json.load(open(os.path.join(b, "eval_sampled.json"))),
    }
    assert bat["run_a"]["batch"] == 6 and bat["run_a"]["batched_with"] == [a, b, b + " (sampled)"]
    assert bat["run_a"]["policy_mode"] == "deterministic" and bat["run_b_sampled"]["policy_mode"] == "sampled"
    assert "sampled policy" in " ".join(bat["run_b_sampled"]["notes"])
    for n in sep:
        for k in ("reward", "length", "path_length", "final_distance", "wall_force"):
            np.testing.assert_allclose(
                bat[n]["per_episode"][k], sep[n]["per_episode"][k], rtol=1e-5, atol=1e-7, err_msg=f"{n} {k}"
            )
    # the slices act differently (else the test could not tell them apart), sampled unlike deterministic
    fd = {n: bat[n]["per_episode"]["final_distance"] for n in bat}
    assert not np.allclose(fd["run_a"], fd["run_b"]) and not np.allclose(fd["run_b"], fd["run_b_sampled"])
    md = open(out + ".md").read()
    assert "| tube | DDPG | 2 |" in md and "| tube | PPO (sampled) | 2 |" in md and "crossed the wall %" in md
    with pytest.raises(SystemExit, match="no action distribution"):
        evaluate.main([a, "--episodes", "2", "--policy-mode", "sampled"])


def test_evaluate_rejects_sources_of_different_envs(tmp_path):
    a, b = _tiny_run(tmp_path, "run_a", 1), _tiny_run(tmp_path, "run_b", 2)
    record = json.load(open(os.path.join(b, "config.json")))
    record["env"]["max_episode_steps"] = 9
    open(os.path.join(b, "config.json"), "w").write(json.dumps(record))
    with pytest.raises(SystemExit, match="must share one env"):
        evaluate.main([a, b, "--episodes", "2"])
    with pytest.raises(SystemExit, match="take one source"):
        evaluate.main([a, a, "--episodes", "2", "--media", str(tmp_path / "m")])
    with pytest.raises(SystemExit, match="would write the same output"):
        evaluate.main([a, a, "--episodes", "2"])
    os.remove(os.path.join(a, "policy.npz"))
    os.makedirs(os.path.join(a, "checkpoints"))
    with pytest.raises(SystemExit, match="no policy.npz; `mjxcath-export"):
        evaluate.main([a, "--episodes", "2"])


def test_evaluate_takes_the_policys_env_and_checks_it_before_building_one(tmp_path):
    """A policy.npz records its env (a NavConfig): evaluation uses it, ``--env.<field>`` flags override it; a
    policy whose observations the env config cannot give is refused from the file alone, and one whose shapes
    differ from the env's before the rollout."""
    obs = np.zeros((64, 64, 1), np.uint8)
    params = PolicyNetwork(SMALL_NET, 2).init(jax.random.PRNGKey(0), obs[None])
    nav = _tiny_nav(max_episode_steps=7)
    path = str(tmp_path / "policy.npz")
    export_policy(path, SMALL_NET, params, 2, obs, env=dataclasses.asdict(nav))

    def resolve(*flags: str) -> evaluate.Source:
        args = evaluate.tyro.cli(evaluate.EvalArgs, args=[path, *flags])
        return evaluate.resolve(args, path, evaluate.env_overrides([path, *flags], args.env))

    assert resolve().env == nav and resolve().algo == "policy"
    assert resolve("--env.max-episode-steps", "9").env == dataclasses.replace(nav, max_episode_steps=9)
    assert (
        resolve("--env.draw-target").env.draw_target and not resolve("--env.no-draw-target").env.draw_target
    )
    with pytest.raises(SystemExit, match="observes 'pixels' but the env config gives obs_type 'state'"):
        resolve("--env.obs-type", "state")
    bare = str(tmp_path / "bare.npz")  # no env recorded: the training default (128 x 128 pixels + proprio)
    obs128 = {"pixels": np.zeros((128, 128, 1), np.uint8), "proprio": np.zeros(5, np.float32)}
    batched = {k: v[None] for k, v in obs128.items()}
    export_policy(
        bare, SMALL_NET, PolicyNetwork(SMALL_NET, 2).init(jax.random.PRNGKey(0), batched), 2, obs128
    )
    args = evaluate.tyro.cli(evaluate.EvalArgs, args=[bare])
    assert evaluate.resolve(args, bare, {}).env == evaluate.TRAIN_ENV
    export_policy(bare, SMALL_NET, params, 2, obs)  # a 64 x 64 policy: refused from the config alone
    with pytest.raises(
        SystemExit,
        match=r"\{'obs': \(64, 64, 1\)\}, the env config gives \{'pixels': \(128, 128, 1\), 'proprio': \(5,\)\}",
    ):
        evaluate.resolve(args, bare, {})
    src = resolve()

    class Env32:
        observation_shape = (32, 32, 1)

    class Env64:
        observation_shape = (64, 64, 1)

    evaluate.check_obs_shapes(src, Env64())
    with pytest.raises(SystemExit, match=r"takes observations \{'obs': \(64, 64, 1\)\}, the env gives"):
        evaluate.check_obs_shapes(src, Env32())
    with pytest.raises(SystemExit, match="not a readable policy.npz"):
        evaluate.resolve(args, str(tmp_path / "missing.npz"), {})


def test_table3_prefers_the_run_eval_json(tmp_path):
    """A run trained without evaluation and evaluated afterwards by evaluate.py: table3 reads eval.json."""
    import table3

    d = _fake_run(tmp_path, "ddpg_s0", "ddpg", 0, [{"step": 600, "train/episode_reward": -4}])
    summary = {
        "reward": {"mean": -12.5, "std": 2.0},
        "wall_force": {"mean": 0.5, "std": 0.1},
        "max_force": {"mean": 3.0, "std": 1.0},
        "force_proxy": {"mean": 1.0, "std": 0.0},
        "time_to_target": {"mean": None, "std": None},
        "outside_lumen": {"mean": 0.0, "std": 0.0},
        "success_rate": 20.0,
        "episodes": 100,
    }
    open(os.path.join(d, "eval.json"), "w").write(json.dumps({"summary": summary}))
    run = table3.read_run(d)
    assert run["eval_source"] == "evaluate.py" and run["eval_episodes"] == 100 and run["steps"] == 600
    md, (row,) = table3.table([run])
    assert row["success %"]["mean"] == pytest.approx(20.0)
    assert row["success %"]["episode_std"] == pytest.approx(40.0)  # sqrt(0.2 * 0.8) over the 100 episodes
    assert "| -12.5 ± 2.0ᵉ |" in md and "| 100 |" in md and row["time (s), successes"]["n"] == 0

    # a PPO run evaluated with --policy-mode both: a second row from eval_sampled.json beside the deterministic one
    p = _fake_run(tmp_path, "ppo_s0", "ppo", 0, [{"step": 600, "train/episode_reward": -4}])
    open(os.path.join(p, "eval.json"), "w").write(json.dumps({"summary": summary}))
    sampled = dict(summary, success_rate=60.0, reward={"mean": -3.0, "std": 1.0})
    open(os.path.join(p, "eval_sampled.json"), "w").write(json.dumps({"summary": sampled}))
    out = str(tmp_path / "t3")
    assert table3.main([d, p, "--out", out]) == 0
    rows = {r["algo"]: r for r in json.load(open(out + ".json"))["rows"]}
    assert sorted(rows) == ["ddpg", "ppo", "ppo+sampled"]
    assert rows["ppo"]["success %"]["mean"] == pytest.approx(20.0)
    assert rows["ppo+sampled"]["success %"]["mean"] == pytest.approx(60.0)
    assert rows["ppo+sampled"]["eval_sources"] == ["evaluate.py (sampled)"]
    assert "| PPO+SAMPLED |" in open(out + ".md").read()
    with pytest.raises(FileNotFoundError):
        table3.read_run(d, sampled=True)  # no eval_sampled.json: not silently the deterministic evaluation


@pytest.mark.slow
def test_batched_policies_under_mujoco_warp_equal_separate_rollouts():
    """Several policies in one MuJoCo Warp batch (``repeats``): each copy equals the policy's own rollout.

    MuJoCo Warp's contact arrays have a leading dim summed over the batch, so the copies must be reset in one
    vmap (concatenating reset states fails with "does not match naconmax"), as on the GPU."""
    import mjxcath
    from mjxcath.eval import (
        RolloutConfig,
        combine_policies,
        rollout,
        sample_tanh_normal,
        select_episodes,
    )

    env = mjxcath.make(
        "navigate",
        impl="warp",
        sim="tiny",
        phantom="tube",
        target="branch",
        obs_type="state",
        num_envs=4,
    )
    push = lambda p, obs, key: jnp.broadcast_to(jnp.asarray([1.0, 0.0]), (obs.shape[0], 2)) * p
    twist = lambda p, obs, key: jnp.broadcast_to(jnp.asarray([0.5, 1.0]), (obs.shape[0], 2)) * p
    # a sampled policy (PPO-style): draws of brax's tanh-normal around [0.5, 0] with std ~0.7, per step key
    out = lambda p: jnp.asarray([0.5, 0.0, 0.0, 0.0]) * p
    sampled = lambda p, obs, key: sample_tanh_normal(jnp.broadcast_to(out(p), (obs.shape[0], 4)), 2, key)
    policies = [(push, 1.0), (twist, 1.0), (sampled, 1.0)]
    cfg = RolloutConfig(num_episodes=2, max_steps=4, chunk=2)
    apply_all, params = combine_policies(policies, 2)
    both = rollout(env, apply_all, params, dataclasses.replace(cfg, repeats=3))
    assert both.head.shape[:2] == (6, 4)
    for k, (apply, p) in enumerate(policies):
        # the sampled copy alone draws the same noise: one stream per step
        alone = rollout(env, apply, p, cfg)
        got = select_episodes(both, 2 * k, 2 * k + 2)
        np.testing.assert_allclose(got.head, alone.head, atol=1e-6)
        np.testing.assert_allclose(got.head0, alone.head0, atol=1e-7)
        np.testing.assert_allclose(got.actions, alone.actions, atol=1e-7)
    assert not np.allclose(both.head[:2], both.head[2:4])  # the two policies moved the wire differently
    assert both.actions.shape == (6, 4, 2)  # the actions applied: each copy's own
    np.testing.assert_array_equal(both.actions[:2], np.broadcast_to([1.0, 0.0], (2, 4, 2)))
    np.testing.assert_array_equal(both.actions[2:4], np.broadcast_to([0.5, 1.0], (2, 4, 2)))
    draws = both.actions[4:]
    assert np.unique(draws[..., 0]).size == draws[..., 0].size  # a fresh draw per env and step
    assert np.all(np.abs(draws) < 1)


def test_table3_training_end_and_mismatched_eval_json(tmp_path):
    """Steps/time at the end of training for DDPG-style (separate eval row) and PPO-style (one row) logs; an
    eval.json of other env settings is not taken for the run's own evaluation."""
    import table3

    p = tmp_path / "progress.csv"
    p.write_text("step,time,eval/success_rate\n10,1.0,\n20,2.0,\n20,3.5,0.5\n")  # DDPG: final eval row apart
    end = table3.training_end(read_progress(str(p)))
    assert end == {"step": 20.0, "time": 2.0, "time_includes_eval": 0.0}
    p.write_text(
        "step,time,eval/success_rate\n10,1.0,\n20,3.5,0.5\n"
    )  # PPO: the last iteration's row has both
    end = table3.training_end(read_progress(str(p)))
    assert end == {"step": 20.0, "time": 3.5, "time_includes_eval": 1.0}
    d = _fake_run(
        tmp_path, "ppo_s0", "ppo", 0, [{"step": 30, "eval/success_rate": 0.25}]
    )  # one row, with eval
    md, (row,) = table3.table([table3.read_run(d)])
    assert row["steps"] == [30.0] and "| 30 |" in md
    summary = {"success_rate": 100.0, "episodes": 5}
    other = {"env": "navigate", "phantom": "arch1", "env_kw": {"sim": "exact"}}
    open(os.path.join(d, "eval.json"), "w").write(json.dumps({"summary": summary, "run_args": other}))
    run = table3.read_run(d)  # run_args.json has env_kw {}: the ad hoc evaluation is not the run's
    assert run["eval_source"] == "trainer" and run["eval"]["eval/success_rate"] == 0.25
    # only the observations differ (an asymmetric run's pixel actor on the pixels env): the same task, taken
    pixels = {"env": "navigate", "phantom": "arch1", "obs_type": "pixels", "env_kw": {}}
    open(os.path.join(d, "eval.json"), "w").write(json.dumps({"summary": summary, "run_args": pixels}))
    run = table3.read_run(d)
    assert run["eval_source"] == "evaluate.py" and run["eval"]["eval/success_rate"] == 1.0


def test_inspect_policy_flags_a_saturated_actor_and_reads_ppo_std(tmp_path):
    """``inspect_policy.summarize`` on exported state policies whose head is set by hand: a DDPG-like actor with
    pre-tanh outputs [-40, +0.5] (push saturated, rotate not), and a PPO-like head [loc, std_raw] whose std is
    softplus(std_raw) + 1e-3."""
    import inspect_policy

    net = NetworkConfig(hidden=(4,), activation="relu")
    obs = np.ones((3, 5), np.float32)

    def exported(name: str, bias: list[float]) -> NumpyPolicy:
        module = PolicyNetwork(net, len(bias))
        params = module.init(jax.random.PRNGKey(0), obs[:1])
        # head = 0 * features + bias: the output is the bias for every observation
        params = jax.tree_util.tree_map_with_path(
            lambda p, x: (
                jnp.asarray(bias, x.dtype)
                if "head" in jax.tree_util.keystr(p) and x.ndim == 1
                else (jnp.zeros_like(x) if "head" in jax.tree_util.keystr(p) else x)
            ),
            params,
        )
        os.makedirs(tmp_path / name)
        return NumpyPolicy(export_policy(str(tmp_path / name), net, params, 2, obs[0], output_size=len(bias)))

    ddpg = inspect_policy.summarize(exported("ddpg", [-40.0, 0.5]), obs)
    assert ddpg["observations"] == 3 and ddpg["saturated"]
    push, rot = ddpg["dims"]
    assert push["pre_tanh_mean"] == pytest.approx(-40.0) and push["saturated_share"] == 1.0
    assert push["action_mean"] == pytest.approx(-1.0)
    assert rot["saturated_share"] == 0.0 and rot["action_mean"] == pytest.approx(np.tanh(0.5), abs=1e-6)
    assert "std_mean" not in push

    ppo = inspect_policy.summarize(exported("ppo", [0.75, 0.0, -0.17, 0.53]), obs)
    assert not ppo["saturated"]
    push, rot = ppo["dims"]
    assert push["action_mean"] == pytest.approx(np.tanh(0.75), abs=1e-6)
    assert push["std_mean"] == pytest.approx(np.log1p(np.exp(-0.17)) + 1e-3, abs=1e-6)
    assert rot["std_mean"] == pytest.approx(np.log1p(np.exp(0.53)) + 1e-3, abs=1e-6)


def test_obs_type_of_reads_the_exported_obs_spec():
    """The env obs_type of a policy.npz's meta: dict -> both, a 3-D spec -> pixels, a 1-D spec -> state."""
    assert obs_type_of(
        {"dict_obs": True, "obs_spec": {"pixels": {"shape": [8, 8, 1]}, "state": {"shape": [3]}}}
    ) == ("both")
    assert obs_type_of({"dict_obs": False, "obs_spec": {"obs": {"shape": [128, 128, 1]}}}) == "pixels"
    assert obs_type_of({"obs_spec": {"obs": {"shape": [7]}}}) == "state"


def test_time_to_success_finds_the_first_evaluation_at_the_threshold(tmp_path):
    import time_to_success as tts

    rows = [
        {"step": 10, "time": 4.0, "eval/success_rate": 0.5},
        {"step": 20, "time": 8.0, "eval/success_rate": 0.96},
        {"step": 30, "time": 12.0, "eval/success_rate": 0.9},
        {"step": 40, "time": 16.0, "eval/success_rate": 1.0},
    ]
    got = tts.reach([{k: str(v) for k, v in r.items()} for r in rows], 0.95)
    assert got["first"] == {"step": 20.0, "time": 8.0, "success": 0.96} and not got["held"]  # fell back at 30
    assert got["best"]["step"] == 40.0 and got["evals"] == 4
    assert tts.reach([{k: str(v) for k, v in r.items()} for r in rows], 0.9)["held"]
    assert tts.reach([{k: str(v) for k, v in r.items()} for r in rows[:1]], 0.95)["first"] is None

    a = _fake_run(tmp_path, "ddpg_s0", "ddpg", 0, [
        {"step": 10, "eval/success_rate": 0.2}, {"step": 20, "eval/success_rate": 1.0},
    ])  # fmt: skip
    b = _fake_run(tmp_path, "ppo_s0", "ppo", 0, [{"step": 10, "eval/success_rate": 0.4}])
    c = _fake_run(tmp_path, "no_eval", "ppo", 0, [{"step": 10, "train/episode_reward": -3}])
    out = tmp_path / "tts"
    assert tts.main([a, b, c, "--out", str(out)]) == 0  # the run without evaluations is skipped
    text = (tmp_path / "tts.md").read_text()
    assert (
        "| 20 | - | - | yes |" in text
        and "never" in text
        and "40 % at 10" in text
        and "no_eval` |" not in text
    )
    with pytest.raises(SystemExit, match="threshold"):
        tts.main([a, "--threshold", "95", "--out", str(out)])
