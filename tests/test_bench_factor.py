"""The factorisation benchmark (``mjxcath.bench.factor``, run by scripts/bench_factor.py): its command line,
the measurement plan, variant parsing, and an end-to-end run on warp's CPU device."""

from __future__ import annotations

import json

import pytest
import tyro

from mjxcath.bench import factor as bf
from mjxcath.sim.physics import PhysicsConfig


def test_command_line_of_the_recorded_gpu_runs() -> None:
    """The command lines of the runs recorded in results/bench_factor_h200_arch1/ (run 3's, then run 2's)."""
    run3 = (
        "--out /root/out --deadline-s 420 --sims nofluid_stiff stiff_euler links42 exact --batch-sizes 4096"
    )
    args = tyro.cli(bf.FactorArgs, args=(run3 + " --variants auto --sweep-variants auto").split())
    assert args == bf.FactorArgs(
        out="/root/out",
        deadline_s=420.0,
        sims=("nofluid_stiff", "stiff_euler", "links42", "exact"),
        batch_sizes=(4096,),
        variants=("auto",),
        sweep_variants=("auto",),
    )
    run2 = (
        "--out /root/out --deadline-s 280 --sims nofluid_stiff --batch-sizes 4096 --variants dense_tile auto"
    )
    args = tyro.cli(bf.FactorArgs, args=(run2 + " dense_tile+bd=128 --no-cpu").split())
    assert args.variants == ("dense_tile", "auto", "dense_tile+bd=128") and args.deadline_s == 280.0
    assert not args.cpu and args.sweep_variants == ("best", "auto")


def test_plan_puts_the_training_default_first() -> None:
    tasks = bf.plan(bf.FactorArgs())
    assert tasks[:4] == [
        ("gpu", "nofluid_stiff", 4096, "auto"),
        ("gpu", "nofluid_stiff", 4096, "dense_tile"),
        ("cpu", "nofluid_stiff", 4096, ""),
        ("gpu", "nofluid_stiff", 4096, "dense_tile+bd=128"),
    ]
    # then the other presets at 4096 envs, before any other batch size
    first_other_batch = next(i for i, t in enumerate(tasks) if t[2] != 4096)
    assert {t[1] for t in tasks[:first_other_batch]} == {"nofluid_stiff", "stiff_euler", "exact", "links42"}
    assert ("cpu", "exact", 4096, "") in tasks and ("gpu", "links42", 256, "best") in tasks


def test_parse_variant() -> None:
    v = bf.parse_variant("dense_tile+bd=128+jac=sparse")
    assert (v.mass_matrix, v.tile_block_dim, v.jacobian) == ("dense_tile", 128, "sparse")
    phys = bf.parse_variant("dense_tile+bd=64").physics(PhysicsConfig(jacobian="auto"))
    assert (phys.mass_matrix, phys.tile_block_dim, phys.jacobian) == ("dense_tile", 64, "auto")
    with pytest.raises(ValueError, match="mass_matrix must be one of"):
        bf.parse_variant("cholesky")
    with pytest.raises(ValueError, match="unknown option"):
        bf.parse_variant("dense_tile+threads=2")


@pytest.mark.slow
def test_cpu_smoke_run(tmp_path) -> None:
    """The whole benchmark on the tiny wire: GPU-path rows checked against MuJoCo C, the rollout baseline, files."""
    args = bf.FactorArgs(
        out=str(tmp_path),
        phantom="tube",
        catheter="tiny",
        sims=("nofluid_stiff",),
        batch_sizes=(2,),
        variants=("auto", "sparse"),
        steps=2,
        warmup_steps=2,
        check_envs=2,
    )
    bf.run(args)
    rows = json.loads((tmp_path / "bench_factor.json").read_text())["rows"]
    gpu = {r["variant"]: r for r in rows if r["kind"] == "gpu"}
    assert set(gpu) == {"auto", "sparse"}
    assert gpu["auto"]["layout"]["tiles"] == [16] and gpu["sparse"]["layout"]["sparse_dofs"] == 16
    for r in gpu.values():
        assert r["check"]["ok"] and r["check"]["head_dev_max_m"] < 1e-6
        assert r["control_steps_per_s"] > 0 and r["overflow"] == []
    cpu = [r for r in rows if r["kind"] == "cpu"]
    assert (
        len(cpu) == 1 and cpu[0]["control_steps_per_s"] > 0 and cpu[0]["start"].startswith("warmed GPU state")
    )
    md = (tmp_path / "BENCH_FACTOR.md").read_text()
    assert "| nofluid_stiff | 2 | sparse | sparse 16 DOFs |" in md and "mujoco.rollout" in md
