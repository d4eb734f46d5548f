"""Faults and bad input of training, end to end: logs that stay faithful across restarts, runs that stop on
divergence, damaged checkpoints, a kill during a checkpoint save, bad command lines of ``mjxcath-train``,
``mjxcath-export`` and ``mjxcath-bench`` (evaluation and the policy runtime: test_reliability_eval.py).
docs/RELIABILITY.md lists every case with the test that checks it."""

from __future__ import annotations

import csv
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
from helpers import corrupt_checkpoint, read_tensorboard_scalars, refused

from mjxcath.algos.checkpoint import latest_checkpoint
from mjxcath.algos.logging import CSVLogger, make_progress_fn
from mjxcath.algos.networks import NetworkConfig
from mjxcath.cli import export, train
from mjxcath.envs.probes import PointMassEnv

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
    return refused(capsys, train.main, argv)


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


@pytest.mark.slow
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
        (["--repeats", "0"], "--repeats must be >= 1, got 0"),
        (["--sim", "fastest"], "--sim 'fastest' is not a sim preset; choose one of"),
        (["--phantom", "aorta"], "--phantom 'aorta' is not a phantom; choose one of"),
    ],
)
def test_bench_refuses_bad_options_naming_them(
    capsys: pytest.CaptureFixture, argv: list[str], message: str
) -> None:
    from mjxcath.cli import bench

    code, text = refused(capsys, bench.main, argv)
    assert code not in (0, None)
    assert message in " ".join(text.replace("│", " ").split())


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
