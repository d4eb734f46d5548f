"""The per-stage profile (``mjxcath.bench.profile``, run by scripts/profile_step.py): the timing tree on hand-made
nodes, and a tiny end-to-end profile from its command line on warp's CPU device."""

from __future__ import annotations

import json

import pytest
import tyro

from mjxcath.bench import profile
from mjxcath.bench import stages as ps

# stage functions of mujoco_warp's step for the exact preset (implicitfast, Newton, fluid) that must be timed
REQUIRED_STAGES = (
    "step",
    "forward",
    "fwd_position",
    "kinematics",
    "com_pos",
    "crb",
    "collision",
    "_narrowphase",
    "make_constraint",
    "transmission",
    "fwd_velocity",
    "passive",
    "rne",
    "fwd_actuation",
    "fwd_acceleration",
    "factor_solve_i",
    "solve",
    "implicit",
    "deriv_smooth_vel",
    "_advance",
)
REQUIRED_CATEGORIES = (
    "kinematics",
    "inertia (crb)",
    "factorisation (M, M - dt D)",
    "collision: broadphase",
    "collision: narrowphase",
    "constraint rows (make_constraint)",
    "constraint solve",
    "passive: springs, damping, fluid",
    "integration",
)


def test_flatten_self_rows_and_categories() -> None:
    """Leaf rows (children and each parent's ``(self)``) sum to the root; categories follow function names."""
    tree = {
        "step": ps.Node(
            0.010,
            2,
            {
                "crb": ps.Node(0.002, 2),
                "collision": ps.Node(
                    0.005, 2, {"nxn_broadphase": ps.Node(0.001, 2), "_narrowphase": ps.Node(0.003, 2)}
                ),
            },
        )
    }
    rows = ps.flatten(tree, steps=2, total_ms=5.0)
    by_path = {r["path"]: r for r in rows}
    assert by_path["step"]["ms"] == pytest.approx(5.0) and by_path["step"]["calls"] == 1.0
    assert by_path["step/(self)"]["ms"] == pytest.approx(1.5)
    assert by_path["step/collision/(self)"]["ms"] == pytest.approx(0.5)
    assert sum(r["ms"] for r in rows if r["leaf"]) == pytest.approx(5.0)
    cats = ps.categorise(rows, 5.0)
    assert cats["collision: narrowphase"]["ms"] == pytest.approx(1.5)
    assert cats["collision: broadphase"]["ms"] == pytest.approx(0.5)
    assert cats["collision: other"]["ms"] == pytest.approx(0.5)
    assert cats["inertia (crb)"]["share"] == pytest.approx(0.2)
    assert cats["other"]["ms"] == pytest.approx(1.5)


def test_events_to_nodes_merges_repeats() -> None:
    """EventTracer traces (ms per call, sub-trace) accumulate into seconds and calls."""
    tree: dict[str, ps.Node] = {}
    for _ in range(2):
        ps.events_to_nodes({"step": ((4.0,), {"solve": ((1.0, 2.0), {})})}, tree)
    assert tree["step"].seconds == pytest.approx(0.008) and tree["step"].calls == 2
    assert (
        tree["step"].children["solve"].seconds == pytest.approx(0.006)
        and tree["step"].children["solve"].calls == 4
    )


@pytest.mark.slow
def test_profile_tiny_cpu(tmp_path) -> None:
    """Tiny catheter in the tube, 4 envs on warp's CPU device: every stage timed, leaf rows sum to the stage total."""
    out_json, out_md = tmp_path / "profile.json", tmp_path / "PROFILE.md"
    args = tyro.cli(
        profile.ProfileArgs,
        args=[
            "--phantom",
            "tube",
            "--catheter",
            "tiny",
            "--sim",
            "exact",
            "--num-envs",
            "4",
            "--steps",
            "3",
            "--warmup-steps",
            "6",
            "--json",
            str(out_json),
            "--markdown",
            str(out_md),
        ],
    )
    profile.run(args)
    doc = json.loads(out_json.read_text())
    (r,) = doc["results"]
    assert r["sim"] == "exact" and r["num_envs"] == 4 and r["model"]["fluid"]
    host = r["host"]
    names = {row["name"] for row in host["stages"]}
    assert set(REQUIRED_STAGES) <= names, set(REQUIRED_STAGES) - names
    assert names & {"nxn_broadphase", "sap_broadphase"}
    timed = [row for row in host["stages"] if not row["path"].endswith("(self)")]
    assert all(row["ms"] > 0 and row["calls"] >= 1 for row in timed)
    # the leaf rows partition the step
    assert sum(row["ms"] for row in host["stages"] if row["leaf"]) == pytest.approx(host["sum_ms"], rel=1e-6)
    # no timing ratio here (the synced stage sum against the unsynced step is the benchmark's number, and on a
    # 2-core CI machine another test worker made it 2.3x once); only that both were measured
    assert r["total_ms"] >= r["total_ms_min"] > 0 and host["step_ms_min"] > 0 and host["sum_ms"] > 0
    assert set(REQUIRED_CATEGORIES) <= set(host["categories"])
    assert sum(c["share"] for c in host["categories"].values()) == pytest.approx(1.0)
    # realistic state: the pushed wire touches the wall, so contacts and constraint rows exist
    assert r["contacts_per_env"]["max"] >= 1 and r["efc_rows_per_env"]["max"] >= 1
    assert 1 <= r["solver_niter"]["mean"] <= r["solver_iterations_cap"]
    assert not r["overflow"]
    assert "skipped" in r["events"]  # no CUDA here
    assert r["env_step"]["ms_per_control_step"] > 0 and r["env_step"]["substeps"] == 3
    assert r["render"]["ms_per_batched_frame"] > 0 and r["render"]["nonblank"]
    md = out_md.read_text()
    assert "Host-timed stages" in md and "| constraint solve |" in md and "solver iterations used" in md
