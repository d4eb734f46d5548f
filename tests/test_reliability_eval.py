"""Faults and bad input of evaluation and of the policy file: bad ``mjxcath-eval`` options and policy files fail
before any env is built, ``eval.json`` is written whole or not at all, and the NumPy-only policy runtime imports and
runs without JAX or MuJoCo. docs/RELIABILITY.md lists every case with the test that checks it."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from helpers import refused

from mjxcath.algos.export import export_policy
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork
from mjxcath.cli import eval_output, evaluate
from mjxcath.envs import NavConfig
from mjxcath.policy_file import read_policy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL_NET = NetworkConfig(cnn_channels=(4, 4, 4), cnn_dense=8, hidden=(8,))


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
    return refused(capsys, evaluate.main, argv)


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

    monkeypatch.setattr(eval_output.json, "dump", dies_mid_write)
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
