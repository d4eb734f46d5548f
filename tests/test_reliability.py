"""Faults and bad input, end to end: logs that stay faithful across restarts, runs that stop on divergence,
damaged checkpoints, a kill during a checkpoint save, bad command lines and policy files, and the NumPy-only
policy runtime. docs/RELIABILITY.md lists every case with the test that checks it."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import corrupt_checkpoint, read_tensorboard_scalars

from mjxcath.algos.checkpoint import latest_checkpoint
from mjxcath.algos.export import export_policy
from mjxcath.algos.logging import CSVLogger, make_progress_fn
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork
from mjxcath.cli import evaluate, export, train
from mjxcath.envs import NavConfig
from mjxcath.envs.probes import PointMassEnv
from mjxcath.policy_file import read_policy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL_NET = NetworkConfig(cnn_channels=(4, 4, 4), cnn_dense=8, hidden=(8,))


def _steps(run: str) -> list[float]:
    with open(os.path.join(run, "progress.csv")) as f:
        return [float(r["step"]) for r in csv.DictReader(f)]


# ---- logs across restarts ----


def test_a_restart_from_scratch_logs_each_step_once(tmp_path: os.PathLike) -> None:
    """A run killed before its first checkpoint starts again at step 0 (``begin(0)``): the rows and TensorBoard
    events of the killed process are dropped, not kept beside the new ones."""
    run = str(tmp_path)
    first = make_progress_fn(run, total_steps=40, progress_bar=False)
    first.begin(0)
    for step in (10, 20, 30):
        first(step, {"train/x": float(step)})
    first.close()  # killed here, no checkpoint
    again = make_progress_fn(run, total_steps=40, progress_bar=False)
    again.begin(0)
    for step in (10, 20, 30, 40):
        again(step, {"train/x": -float(step)})
    again.close()
    assert _steps(run) == [10.0, 20.0, 30.0, 40.0]
    with open(os.path.join(run, "progress.csv")) as f:
        assert [float(r["train/x"]) for r in csv.DictReader(f)] == [-10.0, -20.0, -30.0, -40.0]
    shown = read_tensorboard_scalars(os.path.join(run, "tb"))["train/x"]
    assert shown == [(10, -10.0), (20, -20.0), (30, -30.0), (40, -40.0)]


def test_a_resume_purges_the_replayed_steps_from_tensorboard(tmp_path: os.PathLike) -> None:
    """Killed after step 30 with its last checkpoint at 20: the resumed run logs 30 and 40 again; TensorBoard
    shows 10 and 20 from the first process and 30, 40 from the second, once each."""
    run = str(tmp_path)
    first = make_progress_fn(run, total_steps=40, progress_bar=False)
    for step in (10, 20, 30):
        first(step, {"train/x": float(step)})
    first.close()
    again = make_progress_fn(run, total_steps=40, initial_step=20, progress_bar=False)
    again.begin(20)
    for step in (30, 40):
        again(step, {"train/x": -float(step)})
    again.close()
    assert read_tensorboard_scalars(os.path.join(run, "tb"))["train/x"] == [
        (10, 10.0),
        (20, 20.0),
        (30, -30.0),
        (40, -40.0),
    ]
    assert _steps(run) == [10.0, 20.0, 30.0, 40.0]


def test_a_csv_row_logged_again_replaces_the_later_rows(tmp_path: os.PathLike) -> None:
    """Without ``begin`` (a caller of its own): a step not after the last row drops the rows from it on."""
    run = str(tmp_path)
    with open(os.path.join(run, "progress.csv"), "w") as f:
        f.write("step,time,train/x\n10,5.0,1\n20,7.0,2\n30,9.0,3\n")
    log = CSVLogger(run)
    log(20, {"train/x": 4.0})
    log(30, {"train/x": 5.0})
    with open(os.path.join(run, "progress.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [(float(r["step"]), float(r["train/x"])) for r in rows] == [(10, 1), (20, 4), (30, 5)]
    assert 5.0 <= float(rows[1]["time"]) < 6.0  # goes on from the last kept row


# ---- replay stores what the env applied ----


class _SanitisingPointMass(PointMassEnv):
    """The point mass with the navigation env's action rule: non-finite entries zeroed, then clipped."""

    def applied_action(self, action: jax.Array) -> jax.Array:
        return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)


def test_ddpg_replay_stores_the_action_the_env_applied() -> None:
    """An actor gone NaN (after warm-up, before learning starts): the env steps with zeros, and replay holds
    those zeros, not the NaN actions the actor proposed."""
    from mjxcath.algos.ddpg import DDPGConfig, Learner

    cfg = DDPGConfig(
        warmup_steps=0, learning_starts=10**6, batch_size=4, replay_size=64, noise_std=0.0,
        actor_network=NetworkConfig(hidden=(4,)), critic_network=NetworkConfig(hidden=(4,)),
    )  # fmt: skip
    learner = Learner.create(_SanitisingPointMass(), cfg, 4)
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    ts = ts.replace(actor_params=jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), ts.actor_params))
    ts, _, _ = jax.jit(learner.train_iteration)(ts)
    stored = np.asarray(ts.buffer.data.action[: int(ts.buffer.size)])
    assert stored.shape == (1, 4, 2)
    np.testing.assert_array_equal(stored, 0.0)


# ---- mjxcath-train: bad command lines are refused before anything is written ----


def _refused(capsys: pytest.CaptureFixture, argv: list[str]) -> tuple[int | str | None, str]:
    with pytest.raises(SystemExit) as exc:
        train.main(argv)
    out = capsys.readouterr()
    return exc.value.code, f"{exc.value.code} {out.out} {out.err}"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--gamma", "nan"], "DDPGConfig.gamma must be in [0, 1], got nan"),
        (["--gamma", "2"], "DDPGConfig.gamma must be in [0, 1], got 2.0"),
        (["--actor-lr", "-1"], "DDPGConfig.actor_lr must be >= 0.0, got -1.0"),
        (["--critic-network.hidden", "0"], "--critic-network.hidden must hold sizes >= 1"),
        (["ppo", "--learning-rate", "inf"], "--learning-rate must be a finite number, got inf"),
        (["--env.delta", "nan"], "NavConfig.delta must be > 0 (metres), got nan"),
        (["--env.initial-rotation", "inf"], "--env.initial-rotation must be a finite number, got inf"),
        (["--env.phantom", "nowhere"], "--env.phantom 'nowhere' is not a phantom; choose one of ['arch1'"),
        (["--env.target", "nope"], "--env.target 'nope' is not a target of phantom 'arch1'; choose one of"),
        (["--env.sim", "fastest"], "--env.sim 'fastest' is not a sim preset; choose one of ['exact'"),
        (["--num-devices", "64"], "num_devices = 64 but only"),
        (["--name", "a/b"], "--name 'a/b' must be a plain directory name"),
        (["--total-steps", "lots"], "--total-steps"),  # tyro: not an integer (exit code 2)
        (["--probe", "maze"], "--probe"),  # tyro: not one of bandit, pointmass, imageprobe
        (["--env.obs-type", "sound"], "--env.obs-type"),
    ],
)
def test_train_refuses_bad_options_naming_them(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture, argv: list[str], message: str
) -> None:
    runs = str(tmp_path)
    code, text = _refused(capsys, [*argv, "--runs-dir", runs])
    assert code not in (0, None) and message in text, text
    assert "Traceback" not in text and os.listdir(runs) == []


def test_train_resume_refuses_what_is_not_a_run(tmp_path: os.PathLike, capsys: pytest.CaptureFixture) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "has no config.json: not a run directory" in _refused(capsys, ["--resume", str(empty)])[1]
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text('{"algo": "ddpg", "config": {')
    text = _refused(capsys, ["--resume", str(broken)])[1]
    assert f"cannot resume {broken}" in text and "Traceback" not in text
    (broken / "config.json").write_text(
        '{"algo": "ddpg", "config": {"gamma": 0.5, "warp_speed": 9}, "loop": {}}'
    )
    assert (
        "unknown DDPGConfig fields in saved config: ['warp_speed']"
        in _refused(capsys, ["--resume", str(broken)])[1]
    )
    assert sorted(os.listdir(broken)) == ["config.json"]


# ---- mjxcath-train: faults during a run ----

#: A DDPG run on the bandit probe that takes seconds (4 envs on CPU), as in test_cli.py.
BANDIT = [
    "--probe", "bandit", "--num-envs", "4", "--total-steps", "64", "--no-progress-bar",
    "--updates-per-iteration", "1", "--log-every", "16", "--checkpoint-every", "32", "--warmup-steps", "16",
    "--learning-starts", "16", "--batch-size", "16", "--replay-size", "256", "--gamma", "0",
    "--eval-max-steps", "1", "--actor-network.hidden", "8", "8",
]  # fmt: skip


def _policy(path: str) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        return {k: f[k] for k in f.files if k.startswith("p/")}


def test_a_diverging_run_stops_keeps_its_finite_checkpoint_and_exports_nothing(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture
) -> None:
    """Updates from env step 40 with rewards scaled by 1e38: the critic loss overflows in the chunk ending at 48.
    The run stops there (exit code 1, one line), the checkpoint at 32 is kept (one kept at most: the NaN state
    never rotates it out), no policy.npz; its resume repeats the divergence and stops the same way; the kept
    checkpoint exports."""
    runs, run = str(tmp_path), os.path.join(str(tmp_path), "nan")
    argv = [*BANDIT, "--runs-dir", runs, "--name", "nan", "--learning-starts", "40", "--reward-scale", "1e38"]
    argv += ["--checkpoints-to-keep", "1"]
    for again in (False, True):
        code, text = _refused(capsys, ["--resume", run, "--no-progress-bar"] if again else argv)
        assert code not in (0, None)
        assert "stopped at env step 48: non-finite train/critic_loss = inf" in text
        assert "the newest checkpoint, step 32, is the last finite state" in text and "Traceback" not in text
        assert latest_checkpoint(run) == 32 and os.listdir(os.path.join(run, "checkpoints")) == ["32"]
        assert not os.path.exists(os.path.join(run, "policy.npz"))
        assert _steps(run) == [16.0, 32.0, 48.0]  # the diverged chunk is logged, once
    assert export.main([run, "--out", os.path.join(runs, "p.npz")]) == 0
    assert all(np.all(np.isfinite(v)) for v in _policy(os.path.join(runs, "p.npz")).values())


@pytest.mark.slow
def test_resume_after_a_kill_before_the_first_checkpoint_and_past_a_damaged_one(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture
) -> None:
    """A run whose checkpoints are gone (killed before its first one) resumes from scratch with each step logged
    once in progress.csv and TensorBoard; one whose newest checkpoint is damaged resumes from the one before,
    saying so, and ends with the parameters of the uninterrupted run."""
    runs, run = str(tmp_path), os.path.join(str(tmp_path), "b")
    assert train.main([*BANDIT, "--runs-dir", runs, "--name", "b"]) == 0
    want = _policy(os.path.join(run, "policy.npz"))
    shutil.rmtree(os.path.join(run, "checkpoints"))
    os.remove(os.path.join(run, "policy.npz"))
    assert train.main(["--resume", run, "--no-progress-bar"]) == 0
    assert _steps(run) == [16.0, 32.0, 48.0, 64.0]
    for tag, points in read_tensorboard_scalars(os.path.join(run, "tb")).items():
        assert [s for s, _ in points] == sorted({s for s, _ in points}), tag
    got = _policy(os.path.join(run, "policy.npz"))
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    capsys.readouterr()
    corrupt_checkpoint(run, 64)
    os.remove(os.path.join(run, "policy.npz"))
    assert train.main(["--resume", run, "--no-progress-bar"]) == 0
    err = capsys.readouterr().err
    assert "warning: skipped checkpoint 64" in err and "restored checkpoint 32" in err
    assert "Traceback" not in err and len(err.splitlines()) <= 3
    assert os.listdir(os.path.join(run, "checkpoints.corrupt")) == ["64"] and latest_checkpoint(run) == 64
    assert _steps(run) == [16.0, 32.0, 48.0, 64.0]
    got = _policy(os.path.join(run, "policy.npz"))
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)


#: The child of the kill test: mjxcath-train whose checkpoint save of step $STALL_STEP stalls after its data is
#: written and before orbax renames its temporary folder (a marker file says it got there).
_STALLING_TRAIN = """
import asyncio, os, sys
from orbax.checkpoint._src.path import atomicity

finalize = atomicity.AtomicRenameTemporaryPath.finalize


async def stalled(self):
    if os.path.basename(str(self.get_final())) == os.environ["STALL_STEP"]:
        open(os.environ["STALL_MARK"], "w").close()
        await asyncio.sleep(600)
    return await finalize(self)


atomicity.AtomicRenameTemporaryPath.finalize = stalled
from mjxcath.cli.train import main

raise SystemExit(main(sys.argv[1:]))
"""


def test_sigkill_during_a_checkpoint_save_then_resume_matches_an_uninterrupted_run(
    tmp_path: os.PathLike,
) -> None:
    """mjxcath-train killed (SIGKILL) while it saves its checkpoint at step 64, with the checkpoint's files in
    their temporary folder: the half-written checkpoint is not taken (``--resume`` restores 32), its folder is
    removed, and the resumed run ends with the uninterrupted run's policy."""
    runs = str(tmp_path)
    argv = [*[("96" if a == "64" else a) for a in BANDIT], "--runs-dir", runs]  # --total-steps 96
    mark = os.path.join(runs, "stalled")
    env = {
        **os.environ,
        "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "STALL_STEP": "64",
        "STALL_MARK": mark,
    }
    victim = subprocess.Popen(
        [sys.executable, "-c", _STALLING_TRAIN, *argv, "--name", "killed"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    killed = os.path.join(runs, "killed")
    try:
        deadline = time.time() + 300
        while not os.path.exists(mark):
            assert victim.poll() is None, victim.communicate()[0].decode()[-3000:]
            assert time.time() < deadline, "the save of step 64 never started"
            time.sleep(0.05)
        names = os.listdir(os.path.join(killed, "checkpoints"))
        assert "64" not in names and any(n.startswith("64.") and "tmp" in n for n in names), names
    finally:
        victim.send_signal(signal.SIGKILL)
        victim.wait()
    assert latest_checkpoint(killed) == 32
    assert train.main(["--resume", killed, "--no-progress-bar"]) == 0
    assert sorted(os.listdir(os.path.join(killed, "checkpoints"))) == [
        "32",
        "64",
        "96",
    ]  # no temporary folder
    assert train.main([*argv, "--name", "straight"]) == 0
    want = _policy(os.path.join(runs, "straight", "policy.npz"))
    got = _policy(os.path.join(killed, "policy.npz"))
    assert sorted(got) == sorted(want)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    assert _steps(killed) == [16.0, 32.0, 48.0, 64.0, 80.0, 96.0]


# ---- mjxcath-export: faults ----


def test_export_reports_missing_checkpoints_and_refuses_non_finite_parameters(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    runs, run = str(tmp_path), os.path.join(str(tmp_path), "b")
    assert train.main([*BANDIT, "--runs-dir", runs, "--name", "b"]) == 0
    before = _policy(os.path.join(run, "policy.npz"))
    with pytest.raises(SystemExit, match=r"no checkpoint 50 in .*; checkpoints: \[32, 64\]"):
        export.main([run, "--step", "50"])
    import mjxcath.algos.ddpg as ddpg

    restore = ddpg.restore_policy

    def poisoned(*args: object, **kw: object) -> tuple:
        network, params, size = restore(*args, **kw)
        return network, jax.tree.map(lambda x: np.full_like(x, np.nan), params), size

    monkeypatch.setattr(ddpg, "restore_policy", poisoned)
    with pytest.raises(SystemExit, match=r"refusing to write .*policy.npz: non-finite parameters in "):
        export.main([run])
    monkeypatch.undo()
    after = _policy(os.path.join(run, "policy.npz"))  # the file on disk is left as it was
    assert all(np.array_equal(after[k], before[k]) for k in before)
    shutil.rmtree(os.path.join(run, "checkpoints"))
    with pytest.raises(SystemExit, match=r"has no checkpoints/ folder: no checkpoint to restore"):
        export.main([run])
    with pytest.raises(SystemExit, match=r"cannot read the run .*nowhere: .*not a run directory"):
        export.main([os.path.join(runs, "nowhere")])
    assert "Traceback" not in capsys.readouterr().err


# ---- mjxcath-eval: bad options and bad policy files fail before any env is built ----


def _nav(**kw: object) -> NavConfig:
    """The 8-link wire in the test tube from 64 x 64 pixels (MuJoCo C)."""
    return NavConfig(
        **{
            "phantom": "tube",
            "target": "branch",
            "sim": "tiny",
            "image_size": 64,
            "max_episode_steps": 4,
            "proprio": False,
            **kw,
        }
    )


def _tiny_policy(path: str, nav: NavConfig | None = None) -> str:
    obs = np.zeros((64, 64, 1), np.uint8)
    params = PolicyNetwork(SMALL_NET, 2).init(jax.random.PRNGKey(0), obs[None])
    return export_policy(path, SMALL_NET, params, 2, obs, env=dataclasses.asdict(nav or _nav()))


def _eval_refused(capsys: pytest.CaptureFixture, argv: list[str]) -> tuple[int | str | None, str]:
    with pytest.raises(SystemExit) as exc:
        evaluate.main(argv)
    out = capsys.readouterr()
    return exc.value.code, f"{exc.value.code} {out.out} {out.err}"


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--episodes", "0"], "--episodes must be >= 1, got 0"),
        (
            ["--max-steps", "0"],
            "--max-steps must be >= 1 (leave it out for the env's max_episode_steps), got 0",
        ),
        (["--chunk", "0"], "--chunk must be >= 1, got 0"),
        (["--strip-frames", "0"], "--strip-frames must be >= 1, got 0"),
        (["--gif-frames", "-2"], "--gif-frames must be >= 1, got -2"),
        (["--episodes", "ten"], "--episodes"),
        (["--policy-mode", "greedy"], "--policy-mode"),
    ],
)
def test_eval_refuses_bad_options_naming_them(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture, flags: list[str], message: str
) -> None:
    path = _tiny_policy(str(tmp_path / "policy.npz"))
    code, text = _eval_refused(capsys, [path, *flags])
    assert code == 2 and message in " ".join(text.replace("│", " ").split()), text


def _write(path: str, **arrays: object) -> str:
    np.savez(path, **arrays)
    return path


def test_eval_refuses_bad_policy_files_in_one_line(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture
) -> None:
    """Missing, not an npz, truncated, without or with a foreign meta record, missing meta entries, NaN
    parameters, parameters that do not fit the recorded network, a run directory with a broken config.json, a
    probe run: each is one ``mjxcath-eval:`` line (exit code 1) before any env is built."""
    good = _tiny_policy(str(tmp_path / "good.npz"))
    meta, flat = read_policy(good)
    arrays = {"p/" + k: v for k, v in flat.items()}
    truncated = str(tmp_path / "truncated.npz")
    with open(good, "rb") as f, open(truncated, "wb") as g:
        g.write(f.read()[:300])
    (tmp_path / "garbage.npz").write_bytes(b"\x00not a zip file" * 10)
    lacking = {k: v for k, v in meta.items() if k != "obs_spec"}
    nan = {**arrays, "p/head/bias": np.full_like(arrays["p/head/bias"], np.nan)}
    shuffled = {**arrays, "p/head/kernel": np.zeros((3, 2), np.float32)}
    run = tmp_path / "run"
    run.mkdir()
    _tiny_policy(str(run / "policy.npz"))
    (run / "config.json").write_text("{not json")
    probe = tmp_path / "probe"
    probe.mkdir()
    _tiny_policy(str(probe / "policy.npz"))
    (probe / "config.json").write_text(
        json.dumps({"algo": "ddpg", "config": {}, "loop": {}, "env": None, "probe": "bandit"})
    )
    cases = {
        str(tmp_path / "missing.npz"): "no such policy file",
        str(tmp_path / "garbage.npz"): "not an npz archive",
        truncated: "not an npz archive",
        _write(str(tmp_path / "nometa.npz"), **arrays): "not an mjxcath-policy-v1 file (no 'meta' record)",
        _write(
            str(tmp_path / "foreign.npz"), meta=np.array('{"format": "other"}'), **arrays
        ): "(format 'other')",
        _write(
            str(tmp_path / "lacking.npz"), meta=np.array(json.dumps(lacking)), **arrays
        ): "lacks ['obs_spec']",
        _write(
            str(tmp_path / "nan.npz"), meta=np.array(json.dumps(meta)), **nan
        ): "non-finite parameters in head/bias",
        _write(
            str(tmp_path / "unfit.npz"), meta=np.array(json.dumps(meta)), **shuffled
        ): "do not fit the network",
        str(run): "config.json cannot be read: JSONDecodeError",
        str(probe): "was trained on the bandit probe; evaluation runs the navigation env",
    }
    for path, message in cases.items():
        code, text = _eval_refused(capsys, [path, "--episodes", "1"])
        assert code not in (0, None) and message in text and "Traceback" not in text, (path, text)
        assert "mjxcath-eval: " in text and "evaluated" not in text, (path, text)


def test_eval_names_the_env_it_uses_and_what_a_flag_overrides(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture
) -> None:
    """A policy is evaluated on the env its policy.npz records (its sim preset too), and a line says so; an
    ``--env.sim`` flag overrides it and the line says what it replaced; a phantom or target that does not exist is
    refused with the valid names."""
    path = _tiny_policy(str(tmp_path / "policy.npz"))

    def resolve(*flags: str) -> evaluate.Source:
        args = evaluate.tyro.cli(evaluate.EvalArgs, args=[path, *flags])
        return evaluate.resolve(args, path, evaluate.env_overrides([path, *flags], args.env))

    assert resolve().env == _nav()
    assert f"evaluating on the env {path} records (sim 'tiny', phantom 'tube')" in capsys.readouterr().out
    assert resolve("--env.sim", "exact").env.sim == "exact"
    assert "--env.sim 'exact' overrides its 'tiny'" in capsys.readouterr().out
    with pytest.raises(SystemExit, match=r"--env.phantom 'aorta' is not a phantom; choose one of \['arch1'"):
        resolve("--env.phantom", "aorta")
    with pytest.raises(
        SystemExit, match=r"--env.target 'lsa' is not a target of phantom 'tube'; choose one of"
    ):
        resolve("--env.target", "lsa")
    with pytest.raises(SystemExit, match=r"--env.initial-rotation must be a finite number, got inf"):
        resolve("--env.initial-rotation", "inf")
    with pytest.raises(
        SystemExit, match=r"takes observations \{'obs': \(64, 64, 1\)\}, the env config gives"
    ):
        resolve("--env.frame-stack", "2")


def test_eval_of_a_policy_of_the_wrong_observation_size_exits_at_once(tmp_path: os.PathLike) -> None:
    """A 64 x 64 policy against a 32 x 32 env config, in a process of its own: one line, exit code 1, no env
    built, and the process ends (a timeout would mean it hangs on exit)."""
    path = _tiny_policy(str(tmp_path / "policy.npz"))
    proc = subprocess.run(
        [sys.executable, "-c", "from mjxcath.cli.evaluate import main; raise SystemExit(main())", path,
         "--env.image-size", "32"],
        capture_output=True, text=True, timeout=180, cwd=ROOT,
        env={**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")},
    )  # fmt: skip
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "takes observations {'obs': (64, 64, 1)}, the env config gives {'obs': (32, 32, 1)}" in proc.stderr
    assert "Traceback" not in proc.stderr and "one batch of" not in proc.stdout  # no env was built


def test_eval_json_is_written_whole_or_not_at_all(
    tmp_path: os.PathLike, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An evaluation that fails while writing its eval.json leaves the previous eval.json as it was."""
    path = _tiny_policy(str(tmp_path / "policy.npz"))
    out = str(tmp_path / "eval")
    assert evaluate.main([path, "--episodes", "1", "--out", out]) == 0
    before = open(out + ".json").read()
    assert json.loads(before)["episodes"] == 1

    def dies_mid_write(obj: object, f: object, **kw: object) -> None:
        f.write('{"episodes": 1, "summ')  # type: ignore[attr-defined]
        raise OSError("disk full")

    monkeypatch.setattr(evaluate.json, "dump", dies_mid_write)
    with pytest.raises(OSError, match="disk full"):
        evaluate.main([path, "--episodes", "1", "--out", out])
    assert open(out + ".json").read() == before
    assert sorted(os.listdir(tmp_path)) == ["eval.json", "eval.md", "policy.npz"]


# ---- the NumPy-only policy runtime ----

#: Runs in a fresh interpreter where JAX, MuJoCo, flax, brax and optax cannot be imported: loads the policy with
#: mjxcath.numpy_policy, acts on the observations in argv[2] and saves the actions to argv[3].
_NUMPY_ONLY = """
import importlib.abc, sys

BLOCKED = ("jax", "jaxlib", "mujoco", "flax", "brax", "optax", "orbax", "warp", "tensorflow", "torch")


class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the NumPy-only runtime must not need it")
        return None


sys.meta_path.insert(0, Blocker())
import numpy as np
from mjxcath.numpy_policy import NumpyPolicy

policy = NumpyPolicy(sys.argv[1])
with np.load(sys.argv[2]) as f:
    obs = {k: f[k] for k in f.files}
np.save(sys.argv[3], policy(obs))
loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
assert not loaded, loaded
print("numpy only:", policy.action_size, "actions")
"""


def test_numpy_policy_runs_without_jax_or_mujoco_and_matches_the_jax_policy(tmp_path: os.PathLike) -> None:
    """A dict-observation policy (CNN on pixels, MLP on the state vector): its actions from NumpyPolicy in a
    process where JAX, MuJoCo, flax, brax and optax are unimportable equal the JAX policy's
    (``mjxcath.eval.load_policy``) computed here."""
    from mjxcath.eval import load_policy

    net = NetworkConfig(cnn_channels=(4, 8), cnn_kernels=(4, 3), cnn_strides=(2, 1), cnn_dense=16,
                        state_hidden=(6,), hidden=(8, 8), activation="tanh")  # fmt: skip
    rng = np.random.default_rng(0)
    obs = {
        "pixels": rng.integers(0, 256, (5, 24, 24, 2), dtype=np.uint8),
        "state": rng.normal(size=(5, 7)).astype(np.float32),
    }
    params = PolicyNetwork(net, 4).init(jax.random.PRNGKey(3), jax.tree.map(lambda x: x[:1], obs))
    params = jax.tree.map(lambda x: x * 5.0, params)  # outputs well away from 0 and from tanh's saturation
    path = export_policy(str(tmp_path / "policy.npz"), net, params, 2, jax.tree.map(lambda x: x[0], obs), 4)
    np.savez(tmp_path / "obs.npz", **obs)
    apply, jparams, _ = load_policy(path)
    want = np.asarray(apply(jparams, obs))
    proc = subprocess.run(
        [sys.executable, "-c", _NUMPY_ONLY, path, str(tmp_path / "obs.npz"), str(tmp_path / "actions.npy")],
        capture_output=True, text=True, timeout=120, cwd=str(tmp_path),
        env={**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, "PYTHONPATH": ROOT},
    )  # fmt: skip
    assert proc.returncode == 0 and "numpy only: 2 actions" in proc.stdout, proc.stdout + proc.stderr
    got = np.load(tmp_path / "actions.npy")
    assert got.shape == (5, 2) and np.abs(want).max() > 0.1 and np.std(want) > 0.01
    np.testing.assert_allclose(got, want, atol=2e-5)


# ---- the renderer comparisons need OSMesa: fail under CI, skip elsewhere ----


def test_missing_offscreen_gl_fails_under_ci_and_skips_elsewhere(monkeypatch: pytest.MonkeyPatch) -> None:
    """tests/test_render.py's comparisons with MuJoCo's renderer go through ``helpers.no_offscreen_gl`` when the
    renderer cannot start: with ``CI`` set (``.ci/run`` sets it) the test fails, else it skips saying how to
    install OSMesa."""
    from helpers import no_offscreen_gl

    monkeypatch.setenv("CI", "1")
    with pytest.raises(pytest.fail.Exception, match=r"CI must run the renderer comparisons.*libosmesa6"):
        no_offscreen_gl(RuntimeError("no GL"))
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match=r"install OSMesa: apt-get install libosmesa6"):
        no_offscreen_gl(RuntimeError("no GL"))
    ci = open(os.path.join(ROOT, ".ci", "run")).read()
    assert 'export CI="${CI:-1}"' in ci and "exit 1" in ci.split("libosmesa6", 1)[1]


# ---- mjxcath-bench ----


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--steps", "0"], "--steps must be >= 1, got 0"),
        (["--batch-sizes", "8", "0"], "--batch-sizes must be one or more sizes >= 1, got (8, 0)"),
        (["--num-threads", "0"], "--num-threads must be >= 1"),
        (["--sim", "fastest"], "--sim 'fastest' is not a sim preset; choose one of"),
        (["--phantom", "aorta"], "--phantom 'aorta' is not a phantom; choose one of"),
    ],
)
def test_bench_refuses_bad_options_naming_them(
    capsys: pytest.CaptureFixture, argv: list[str], message: str
) -> None:
    from mjxcath.cli import bench

    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    out = capsys.readouterr()
    assert exc.value.code not in (0, None)
    assert message in " ".join(f"{exc.value.code} {out.out} {out.err}".replace("│", " ").split())


def test_a_progress_row_cut_short_by_a_kill_is_dropped(
    tmp_path: os.PathLike, capsys: pytest.CaptureFixture
) -> None:
    """A kill in the middle of appending a row leaves half a line: the next logger says it dropped it, and the
    run's rows go on from the last whole one."""
    run = str(tmp_path)
    with open(os.path.join(run, "progress.csv"), "w") as f:
        f.write("step,time,train/x\n10,5.0,1\n20,7.0,2\n30,9.0,1e-")
    log = CSVLogger(run, resume_step=20)
    assert "dropped 1 unreadable row(s)" in capsys.readouterr().err
    log(30, {"train/x": 3.0})
    assert _steps(run) == [10.0, 20.0, 30.0]


def test_the_reliability_page_names_tests_that_exist() -> None:
    """docs/RELIABILITY.md: every case names a test, and every test it names exists."""
    import ast
    import re

    page = open(os.path.join(ROOT, "docs", "RELIABILITY.md")).read()
    rows = [line for line in page.splitlines() if re.match(r"^\| \d+ \|", line)]
    assert len(rows) >= 30 and all("::test_" in row for row in rows)
    for path, name in set(re.findall(r"`(test_\w+\.py)::(\w+)`", page)):
        tree = ast.parse(open(os.path.join(ROOT, "tests", path)).read())
        assert name in {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}, (path, name)
