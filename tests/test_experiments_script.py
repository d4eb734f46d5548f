"""``scripts/experiments.sh ladder``: the commands each rung runs, with the trainers and scripts replaced by stubs
that record their arguments (no training, no GPU)."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

STUB = """#!/usr/bin/env bash
# record the command; make the files the next command of the ladder reads
echo "$(basename "$0") $*" >> "$STUB_LOG"
prev=""
for a in "$@"; do
  [ "$prev" = "--name" ] && mkdir -p "$RUNS/$a"  # mjxcath-train's run folder
  if [ "$prev" = "--out" ]; then
    case "$1" in
      *record_demos.py) mkdir -p "$(dirname "$a")" && touch "$a" ;;
      *train_bc.py) mkdir -p "$a" && touch "$a/policy.npz" ;;
    esac
  fi
  prev=$a
done
"""


def ladder(tmp_path, rungs: str, **env_vars: str) -> list[str]:
    """The commands ``RUNGS=rungs experiments.sh ladder`` runs (with ``env_vars`` set), in order."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    for name in ("python", "mjxcath-train", "mjxcath-eval"):
        (bin_dir / name).write_text(STUB)
        (bin_dir / name).chmod(0o755)
    log = tmp_path / "log"
    log.unlink(missing_ok=True)
    env = dict(
        os.environ,
        PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
        STUB_LOG=str(log),
        RUNS=str(tmp_path / "runs"),
        RUNGS=rungs,
        **env_vars,
    )
    subprocess.run(
        ["bash", "scripts/experiments.sh", "ladder"],
        cwd=ROOT,
        env=env,
        check=True,
        timeout=120,
        capture_output=True,
        text=True,
    )
    return log.read_text().splitlines()


@pytest.mark.skipif(shutil.which("flock") is None, reason="the demonstration rungs lock with flock(1)")
def test_ppo_on_the_pool_starts_from_the_experts_clone_recorded_on_the_pool(tmp_path) -> None:
    cmds = ladder(tmp_path, "ppo_demos_pool ppo_demos_arch2:1")
    runs = tmp_path / "runs"
    record = [c for c in cmds if "record_demos.py" in c]
    assert len(record) == 2  # one recording per phantom
    pool_rec = next(c for c in record if "demos/pool.npz" in c)
    assert "--env.arch-pool 32 --env.arch-pool-seed 0" in pool_rec and "--env.phantom" not in pool_rec
    assert any("--env.phantom arch2" in c and "demos/arch2.npz" in c for c in record)
    clone = [c for c in cmds if "train_bc.py" in c]
    assert any(f"{runs}/demos/pool.npz --out {runs}/bc_pool" in c for c in clone)
    train = [c for c in cmds if c.startswith("mjxcath-train ppo")]
    pool_run = next(c for c in train if "--name ppo_demos_pool " in c)
    assert "--env.arch-pool 32 --env.arch-pool-seed 0" in pool_run
    assert f"--init-actor {runs}/bc_pool/policy.npz" in pool_run and "--value-warmup-steps 100000" in pool_run
    arch2_run = next(c for c in train if "--name ppo_demos_arch2_s1 " in c)
    assert "--env.phantom arch2" in arch2_run and "--seed 1" in arch2_run
    assert f"--init-actor {runs}/bc_arch2/policy.npz" in arch2_run
    # the single-arch runs are evaluated and checked; the pool run is left to `generalise`
    evals = [c for c in cmds if c.startswith("mjxcath-eval")]
    assert len(evals) == 1 and "ppo_demos_arch2_s1" in evals[0] and "ppo_demos_pool" not in evals[0]
    checks = [c for c in cmds if "critic_check.py" in c]
    assert all("--episodes 100" in c for c in checks)  # its standard error well under the 15 % target
    assert sorted(c.split()[2] for c in checks) == [f"{runs}/ppo_demos_arch2_s1", f"{runs}/ppo_demos_pool"]


@pytest.mark.parametrize("train", ["1", "0"])
def test_the_ladder_refuses_an_unknown_rung(tmp_path, train) -> None:
    with pytest.raises(subprocess.CalledProcessError) as err:
        ladder(tmp_path, "ddpg_nonsense", TRAIN=train)
    # named as misspelt, not as a run without a policy
    assert "unknown rung ddpg_nonsense" in err.value.stderr


def test_an_ablation_rung_is_the_pixel_rung_to_100k_env_steps_with_its_one_change(tmp_path) -> None:
    cmds = ladder(tmp_path, "ablate_recipe_arch2 ablate_noshaping_arch2 ablate_notd3_arch2:1", EVAL="0")
    train = {c.split("--name ")[1].split()[0]: c.split() for c in cmds if c.startswith("mjxcath-train")}
    assert set(train) == {"ablate_recipe_arch2", "ablate_noshaping_arch2", "ablate_notd3_arch2_s1"}

    def last(argv: list[str], flag: str) -> str:  # the value the trainer reads: the last occurrence wins
        return argv[len(argv) - 1 - argv[::-1].index(flag) + 1]

    recipe, noshaping, notd3 = (
        train[n] for n in ("ablate_recipe_arch2", "ablate_noshaping_arch2", "ablate_notd3_arch2_s1")
    )
    for argv in (recipe, noshaping, notd3):
        assert last(argv, "--total-steps") == "100000" and last(argv, "--num-envs") == "256"
        assert last(argv, "--env.phantom") == "arch2"

    # each differs from the recipe's command by its own change alone
    def without(argv: list[str], *drop: str) -> list[str]:  # argv less the flags in drop (and their values)
        out, skip = [], False
        for a in argv:
            if skip:
                skip = False
            elif a in drop:
                skip = a not in ("--no-twin-critics",)
            else:
                out.append(a)
        return out

    assert without(noshaping, "--name", "--env.shaping") == without(recipe, "--name")
    assert without(notd3, "--name", "--seed", "--target-noise", "--no-twin-critics") == without(
        recipe, "--name", "--seed"
    )
    assert last(noshaping, "--env.shaping") == "0" and "--env.shaping" not in recipe
    assert (
        "--no-twin-critics" in notd3 and last(notd3, "--target-noise") == "0" and last(notd3, "--seed") == "1"
    )
    assert "--no-twin-critics" not in recipe and "--target-noise" not in recipe
    # EVAL=0: training only
    assert not [c for c in cmds if c.startswith("mjxcath-eval") or "critic_check.py" in c or "table3.py" in c]


def test_the_ladder_refuses_an_unknown_ablation(tmp_path) -> None:
    with pytest.raises(subprocess.CalledProcessError):
        ladder(tmp_path, "ablate_nonsense_arch2")


def test_train_0_evaluates_and_checks_the_runs_as_they_are(tmp_path) -> None:
    runs = tmp_path / "runs"
    with pytest.raises(subprocess.CalledProcessError):  # nothing trained yet
        ladder(tmp_path, "ddpg_pixels_arch2:3", TRAIN="0")
    for seed in (3, 4):
        (runs / f"ddpg_pixels_arch2_s{seed}").mkdir(parents=True)
        (runs / f"ddpg_pixels_arch2_s{seed}" / "policy.npz").touch()
    cmds = ladder(tmp_path, "ddpg_pixels_arch2:3 ddpg_pixels_arch2:4", TRAIN="0")
    assert not [c for c in cmds if c.startswith("mjxcath-train")]
    evals = [c for c in cmds if c.startswith("mjxcath-eval")]
    assert evals == [
        f"mjxcath-eval {runs}/ddpg_pixels_arch2_s3 {runs}/ddpg_pixels_arch2_s4 --env.phantom arch2 "
        "--env.obs-type pixels --episodes 100"
    ]
    assert sorted(c.split()[2] for c in cmds if "critic_check.py" in c) == [
        f"{runs}/ddpg_pixels_arch2_s3",
        f"{runs}/ddpg_pixels_arch2_s4",
    ]
