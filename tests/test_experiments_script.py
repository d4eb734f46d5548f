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


def ladder(tmp_path, rungs: str) -> list[str]:
    """The commands ``RUNGS=rungs experiments.sh ladder`` runs, in order."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name in ("python", "mjxcath-train", "mjxcath-eval"):
        (bin_dir / name).write_text(STUB)
        (bin_dir / name).chmod(0o755)
    log = tmp_path / "log"
    env = dict(
        os.environ,
        PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}",
        STUB_LOG=str(log),
        RUNS=str(tmp_path / "runs"),
        RUNGS=rungs,
    )
    subprocess.run(["bash", "scripts/experiments.sh", "ladder"], cwd=ROOT, env=env, check=True, timeout=120)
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


def test_the_ladder_refuses_an_unknown_rung(tmp_path) -> None:
    with pytest.raises(subprocess.CalledProcessError):
        ladder(tmp_path, "ddpg_nonsense")
