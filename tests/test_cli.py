"""The command line (``mjxcath.cli``): the config tree's parse, run directories (refusing an existing run, resume
and its extension), validation before anything is written, the CPU default run, export, and the scripts that wrap
the entry points."""

from __future__ import annotations

import csv
import json
import os
import runpy
import sys

import jax
import numpy as np
import pytest

from mjxcath.algos.checkpoint import latest_checkpoint
from mjxcath.algos.ddpg import DDPGConfig
from mjxcath.algos.ppo import PPOConfig
from mjxcath.cli import export, train
from mjxcath.cli.runs import nav_config_from, read_run
from mjxcath.envs import NavConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# ---- parsing ----


def test_the_config_tree_parses() -> None:
    a = train.parse(["--num-envs", "8"])
    assert isinstance(a.algo, DDPGConfig) and a.algo == DDPGConfig() and a.loop.num_envs == 8
    assert a.env == train.TRAIN_ENV and a.probe is None and a.run_dir == os.path.join("runs", "ddpg_arch1_s0")
    b = train.parse(["ppo", "--num-envs", "8", "--clip-eps", "0.1"])
    assert isinstance(b.algo, PPOConfig) and b.algo.clipping_epsilon == 0.1 and b.loop.num_envs == 8
    c = train.parse(["--num-envs", "8", "ppo", "--env.phantom", "arch2"])
    assert isinstance(c.algo, PPOConfig) and c.loop.num_envs == 8 and c.env.phantom == "arch2"
    d = train.parse(
        ["--total-steps", "600000", "--seed", "1", "--gamma", "0.5", "--actor-network.hidden", "8", "8"]
    )
    assert (d.loop.total_steps, d.loop.seed, d.algo.gamma, d.algo.actor_network.hidden) == (
        600000,
        1,
        0.5,
        (8, 8),
    )
    e = train.parse(["--probe", "bandit", "--name", "x", "--runs-dir", "r", "--no-progress-bar"])
    assert e.probe == "bandit" and e.run_dir == os.path.join("r", "x") and not e.progress_bar


def test_recorded_env_fields_make_the_nav_config() -> None:
    # a run's config.json or a policy's meta gives NavConfig fields as JSON values; none recorded: the training default
    assert nav_config_from(None) == NavConfig() == train.TRAIN_ENV
    got = nav_config_from(
        {"phantom": "arch2", "obs_type": "state", "initial_rotation": 0.0, "arch_pool_types": [2]}
    )
    assert (got.phantom, got.obs_type, got.initial_rotation, got.arch_pool_types) == (
        "arch2",
        "state",
        0.0,
        (2,),
    )
    assert got.sim == NavConfig().sim  # fields not recorded keep their defaults
    with pytest.raises((TypeError, ValueError)):
        nav_config_from({"no_such_field": 1})


def test_bad_values_are_refused_with_the_field_and_its_range(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        train.parse(["--total-steps", "-5"])
    assert exc.value.code == 2
    err = capsys.readouterr()
    assert "LoopConfig.total_steps must be >= 1, got -5" in err.out + err.err
    with pytest.raises(SystemExit):
        train.parse(["ppo", "--gae-lambda", "2"])
    err = capsys.readouterr()
    assert "PPOConfig.gae_lambda must be in [0, 1], got 2.0" in err.out + err.err


# ---- runs ----

#: A DDPG run on the bandit probe that takes seconds (4 envs on CPU: the default without --num-envs).
BANDIT = [
    "--probe", "bandit", "--num-envs", "4", "--total-steps", "64", "--no-progress-bar", "--updates-per-iteration", "1",
    "--log-every", "16", "--checkpoint-every", "32", "--warmup-steps", "16", "--learning-starts", "16",
    "--batch-size", "16", "--replay-size", "256", "--gamma", "0", "--eval-max-steps", "1",
    "--actor-network.hidden", "8", "8", "--actor-preact-penalty", "0.01",
]  # fmt: skip


def test_train_resume_extend_and_export(tmp_path: os.PathLike, capsys: pytest.CaptureFixture) -> None:
    runs = str(tmp_path)
    assert train.main([*BANDIT, "--runs-dir", runs, "--name", "b"]) == 0
    run = os.path.join(runs, "b")
    saved = json.load(open(os.path.join(run, "config.json")))
    assert saved["algo"] == "ddpg" and saved["probe"] == "bandit" and saved["env"] is None
    assert (
        saved["config"]["actor_network"]["hidden"] == [8, 8]
        and saved["config"]["actor_preact_penalty"] == 0.01
    )
    assert saved["loop"]["total_steps"] == 64 and saved["loop"]["log_every"] == 16
    assert saved["loop"]["num_envs"] == 4
    assert latest_checkpoint(run) == 64
    # the saturation diagnostics reach progress.csv: finite in the last training row (updates ran), a share in [0, 1]
    with open(os.path.join(run, "progress.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [float(r["step"]) for r in rows] == [16.0, 32.0, 48.0, 64.0]
    assert float(rows[-1]["train/updates"]) > 0 and np.isfinite(float(rows[-1]["train/preact_abs"]))
    assert 0.0 <= float(rows[-1]["train/saturated"]) <= 1.0 and rows[-1]["eval/episode_reward"]
    for name in ("progress.csv", "policy.npz", "config.json", "tb"):
        assert os.path.exists(os.path.join(run, name)), name

    # the name is taken: refused, naming the way to continue it and the way to start it again
    with pytest.raises(SystemExit, match=r"--resume .*b continues that run, --overwrite starts it again"):
        train.main([*BANDIT, "--runs-dir", runs, "--name", "b"])
    # --resume takes the run's own config: any other setting is refused by name, a smaller budget too
    with pytest.raises(SystemExit, match=r"not --seed, --gamma"):
        train.main(["--resume", run, "--seed", "3", "--gamma", "0.5"])
    with pytest.raises(SystemExit, match="not ppo"):
        train.main(["--resume", run, "ppo"])
    with pytest.raises(SystemExit, match="--total-steps 32 is below the run's 64"):
        train.main(["--resume", run, "--total-steps", "32"])
    assert train.main(["--resume", run, "--no-progress-bar"]) == 0  # already complete: nothing to do
    assert read_run(run).loop["total_steps"] == 64
    # a larger --total-steps extends it from its last checkpoint; past a time allowance it stops at the next
    # boundary with a policy and a checkpoint, and says how to go on
    assert (
        train.main(["--resume", run, "--total-steps", "96", "--time-limit-s", "1e-9", "--no-progress-bar"])
        == 0
    )
    assert (
        latest_checkpoint(run) == 80
        and "stopped at the time limit (1e-09 s) after 80 of 96" in capsys.readouterr().out
    )
    assert train.main(["--resume", run, "--time-limit-s", "0", "--no-progress-bar"]) == 0
    assert latest_checkpoint(run) == 96 and read_run(run).loop["total_steps"] == 96
    with open(os.path.join(run, "progress.csv")) as f:
        assert [float(r["step"]) for r in csv.DictReader(f)] == [16.0, 32.0, 48.0, 64.0, 80.0, 96.0]
    with open(os.path.join(run, "provenance.json")) as f:  # every start: where it began, with what, on what
        starts = json.load(f)["starts"]
    assert [s["from_step"] for s in starts] == [0, 64, 64, 80]
    assert "--total-steps 96" in starts[-2]["command"] and starts[0]["command"].startswith(
        "mjxcath-train --probe"
    )
    assert all(s["commit"] and s["versions"]["jax"] == jax.__version__ and s["device"] for s in starts)

    assert export.main([run, "--out", os.path.join(runs, "p.npz"), "--check"]) == 0
    np.testing.assert_array_equal(
        np.load(os.path.join(runs, "p.npz"))["p/head/kernel"],
        np.load(os.path.join(run, "policy.npz"))["p/head/kernel"],
    )
    # --overwrite starts it again
    assert train.main([*BANDIT, "--runs-dir", runs, "--name", "b", "--overwrite"]) == 0
    assert latest_checkpoint(run) == 64 and read_run(run).loop["total_steps"] == 64


def test_nothing_is_written_before_the_config_and_env_are_valid(tmp_path: os.PathLike) -> None:
    runs = str(tmp_path)
    with pytest.raises(
        SystemExit, match="num_envs \\* unroll_length = 6 \\* 32 is not divisible by num_minibatches = 5"
    ):
        train.main(
            ["ppo", "--probe", "bandit", "--num-envs", "6", "--num-minibatches", "5", "--runs-dir", runs]
        )
    with pytest.raises(
        SystemExit, match=r"--env.phantom 'nowhere' is not a phantom; choose one of \['arch1'"
    ):
        train.main(["--env.phantom", "nowhere", "--runs-dir", runs, "--name", "n"])
    assert os.listdir(runs) == []


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the CPU default applies without an accelerator")
def test_cpu_default_run_is_a_short_learning_run(capsys: pytest.CaptureFixture) -> None:
    """Without --num-envs a CPU run is a short learning run from the state on MuJoCo C (a notice
    says so); the GPU defaults stay."""
    args = train.TrainArgs()
    assert args.algo.replay_ratio == 0.125 and args.loop.num_envs == 1024 and args.env.obs_type == "pixels"
    short = train.cpu_default(args, set())
    assert (short.loop.num_envs, short.loop.total_steps) == (train.CPU_NUM_ENVS, train.CPU_TOTAL_STEPS)
    assert all(getattr(short.algo, k) == v for k, v in train.CPU_ALGO.items())
    assert short.env.obs_type == "state" and short.env.impl is None  # None: MuJoCo C on a CPU
    assert (
        short.loop.eval_max_steps == train.CPU_EVAL_MAX_STEPS
        and short.loop.eval_episodes == train.CPU_EVAL_EPISODES
        and short.loop.log_every == train.CPU_TOTAL_STEPS // 10
        and short.loop.eval_every == 0  # one evaluation, at the end
    )
    assert "notice: no accelerator found" in capsys.readouterr().out
    # --total-steps alone sets the length of the same CPU run (not 1024 rendered envs at the GPU's settings)
    sized = train.cpu_default(train.parse(["ddpg", "--total-steps", "80000"]), {"--total-steps"})
    assert (sized.loop.num_envs, sized.loop.total_steps, sized.loop.log_every) == (
        train.CPU_NUM_ENVS,
        80000,
        8000,
    )
    assert sized.env.obs_type == "state" and all(
        getattr(sized.algo, k) == v for k, v in train.CPU_ALGO.items()
    )
    assert (sized.loop.eval_episodes, sized.loop.eval_max_steps) == (
        train.CPU_EVAL_EPISODES,
        train.CPU_EVAL_MAX_STEPS,
    )
    assert train.cpu_default(args, {"--num-envs"}) == args
    pixels = train.cpu_default(args, {"--env.obs-type"})  # an observation the user chose stays
    assert pixels.env.obs_type == "pixels"
    # so do the learner's and the evaluation's values the user gave; the others still get the short run's
    given = train.parse(["ddpg", "--replay-ratio", "1.0", "--eval-episodes", "100", "--batch-size", "64"])
    kept = train.cpu_default(given, {"--replay-ratio", "--eval-episodes", "--batch-size"})
    assert (kept.algo.replay_ratio, kept.algo.batch_size, kept.loop.eval_episodes) == (1.0, 64, 100)
    assert kept.algo.warmup_steps == train.CPU_ALGO["warmup_steps"]
    assert kept.loop.eval_max_steps == train.CPU_EVAL_MAX_STEPS and kept.env.obs_type == "state"
    ppo = train.cpu_default(train.parse(["ppo"]), set())
    ppo.algo.check_loop(ppo.loop)  # PPO's minibatches still split the short run's iterations


# ---- scripts ----


def test_scripts_wrap_the_entry_points_and_import_no_script(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """``python scripts/train_mjx.py`` is ``mjxcath-train`` (and likewise eval/export); no script reaches into
    another through ``sys.path``."""
    for script, module in (("train_mjx", "train"), ("evaluate", "evaluate"), ("export_policy", "export")):
        text = open(os.path.join(ROOT, "scripts", f"{script}.py")).read()
        assert f"from mjxcath.cli.{module} import main" in text and "raise SystemExit(main())" in text
    for name in sorted(os.listdir(os.path.join(ROOT, "scripts"))):
        if name.endswith(".py"):
            assert "sys.path.insert" not in open(os.path.join(ROOT, "scripts", name)).read(), name
    # run as a script (``__main__``) in this process: a new interpreter would spend ~8 s importing jax and MJX
    monkeypatch.setattr(sys, "argv", [os.path.join(ROOT, "scripts", "train_mjx.py"), "ppo", "--help"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(sys.argv[0], run_name="__main__")
    out = capsys.readouterr().out
    assert exit_info.value.code == 0 and "--clip-eps" in out and "--num-envs" in out, out[-2000:]


def test_pyproject_declares_the_entry_points() -> None:
    text = open(os.path.join(ROOT, "pyproject.toml")).read()
    for line in (
        'mjxcath-train = "mjxcath.cli.train:main"',
        'mjxcath-eval = "mjxcath.cli.evaluate:main"',
        'mjxcath-export = "mjxcath.cli.export:main"',
        'mjxcath-bench = "mjxcath.cli.bench:main"',
    ):
        assert line in text, line
