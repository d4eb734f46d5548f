"""Recorded open-loop action sequences reach the BCA target (MuJoCo C) without the head leaving the lumen."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

import mjxcath.sim.phantoms.arch  # noqa: F401  (registers the arches)
from mjxcath.sim.fidelity import depth_outside_lumen, lumen_segments
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.presets import get_sim_preset
from mjxcath.sim.scene import build_scene

DATA = Path(__file__).resolve().parents[1] / "mjxcath" / "sim" / "phantoms" / "data"
SUCCESS_RADIUS = 0.008
"""The paper's success radius (m)."""


def replay_c(rec: dict, sim: str) -> tuple[np.ndarray, np.ndarray]:
    """Replay ``rec["actions"]`` (T, 2) open-loop from reset in MuJoCo C with the sim preset ``sim``.

    Returns the head-target distance (T,) and the head-outside-lumen flag (T,) per control step.
    """
    cath, phys = get_sim_preset(sim)
    phantom = get_phantom(rec["phantom"])
    sc = build_scene(cath, phantom, phys)
    m = sc.model
    d = mujoco.MjData(m)
    target = m.site_pos[sc.target_sites[rec["target"]]]
    actions = np.asarray(rec["actions"], float)
    segs, radii, _ = lumen_segments(phantom)  # the env's head_outside_lumen test: depth > 0
    dist, out = np.zeros(len(actions)), np.zeros(len(actions), bool)
    for t, a in enumerate(actions):
        d.ctrl[:] = a
        for _ in range(phys.substeps):
            mujoco.mj_step(m, d)
        head = d.site_xpos[sc.head_site]
        dist[t] = np.linalg.norm(head - target)
        out[t] = depth_outside_lumen(head[None], segs, radii)[0][0] > 0
    return dist, out


def _recorded() -> list[Path]:
    return sorted(DATA.glob("reach_*_bca*.json"))


def test_sequences_are_recorded() -> None:
    """The arch1 and arch2 BCA sequences exist, planned in ``nofluid`` and in the training default
    ``nofluid_stiff`` (so the replay tests below cannot pass vacuously)."""
    for arch in ("arch1", "arch2"):
        assert (DATA / f"reach_{arch}_bca.json").exists() and (
            DATA / f"reach_{arch}_bca_nofluid_stiff.json"
        ).exists()


@pytest.mark.parametrize("path", _recorded(), ids=lambda p: p.stem)
def test_recorded_sequence_reaches_bca(path: Path) -> None:
    """Open-loop replay in MuJoCo C with the preset it was planned in (``rec["sim"]``): within 8 mm of the BCA,
    head inside the lumen until then."""
    rec = json.loads(path.read_text())
    dist, out = replay_c(rec, rec["sim"])
    hit = np.flatnonzero(dist <= SUCCESS_RADIUS)
    assert len(hit), f"closest {dist.min() * 1e3:.1f} mm"
    assert not out[: hit[0] + 1].any(), "head left the lumen before reaching the target"
    assert abs(dist.min() * 1e3 - rec[rec["sim"]]["best_distance_mm"]) < 0.05  # the recorded result


@pytest.mark.slow
@pytest.mark.parametrize("path", _recorded(), ids=lambda p: p.stem)
def test_recorded_sequence_reaches_bca_exact(path: Path) -> None:
    """Open-loop replay in MuJoCo C with the fluid model (``exact``, ~20 s per 100 steps on one core): the
    recorded ``exact`` result is reproduced, the head stays inside the lumen, and where the recording says the
    replay reaches the target, it does."""
    rec = json.loads(path.read_text())
    dist, out = replay_c(rec, "exact")
    assert abs(dist.min() * 1e3 - rec["exact"]["best_distance_mm"]) < 0.05
    hit = np.flatnonzero(dist <= SUCCESS_RADIUS)
    if rec["exact"]["first_success_step"] is None:
        assert not len(hit) and not out.any()
        return
    assert len(hit), f"closest {dist.min() * 1e3:.1f} mm"
    assert not out[: hit[0] + 1].any()


def test_constant_action_baseline() -> None:
    """scripts/constant_baseline.py: the measured fact docs/RESULTS.md builds on (a constant full push with full
    rotation reaches arch1's BCA in the training preset, well inside 2000 steps; full push alone does not)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import constant_baseline as cb

    rng = np.random.default_rng(0)
    offsets = np.array([cb.ball_offset(rng, 0.001) for _ in range(200)])
    assert np.linalg.norm(offsets, axis=1).max() <= 0.001 and np.abs(offsets.mean(0)).max() < 2e-4
    hit = cb.run_constant("arch1", (1.0, -1.0), episodes=1, max_steps=150, sim="nofluid_stiff")
    assert (
        hit["success_rate"] == 100.0
        and 50 < hit["steps_to_target"] < 120
        and hit["episodes_crossing_wall"] == 0
    )
    miss = cb.run_constant("arch1", (1.0, 0.0), episodes=1, max_steps=40, sim="nofluid_stiff")
    assert miss["success_rate"] == 0.0 and miss["steps_to_target"] is None and miss["closest_mm_median"] > 30
    # the env's random initial rotation: the same push from a turned wire takes the tip elsewhere, seeded
    turned = [
        cb.run_constant("arch1", (1.0, 0.0), 1, 40, "nofluid_stiff", initial_rotation=np.pi)["per_episode"][0]
        for _ in range(2)
    ]
    assert turned[0] == turned[1] and abs(turned[0]["final_mm"] - miss["per_episode"][0]["final_mm"]) > 0.5


def test_noise_baseline_moves_the_wire_and_is_seeded() -> None:
    """constant_baseline --noise-std: zero mode plus exploration-like noise inserts the wire (the held zero action
    alone does not), the same seed gives the same episodes, and bad --actions are refused."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import constant_baseline as cb

    kw = dict(episodes=1, max_steps=40, sim="nofluid_stiff")
    still = cb.run_constant("arch1", (0.0, 0.0), **kw)["per_episode"][0]
    noisy = cb.run_constant("arch1", (0.0, 0.0), noise_std=0.82, **kw)["per_episode"][0]
    again = cb.run_constant("arch1", (0.0, 0.0), noise_std=0.82, **kw)["per_episode"][0]
    assert noisy == again
    assert still["closest_mm"] > 100.0  # no push, no insertion: the head stays ~10 cm from the BCA
    # a push/pull random walk that cannot retract past the start drifts in (measured: 104 -> 76 mm in 40 steps)
    assert noisy["closest_mm"] < still["closest_mm"] - 10.0
    for bad in (["--action", "2,0"], ["--action=nan,0"], ["--action", "1"], ["--noise-std", "-1"]):
        with pytest.raises(SystemExit):
            cb.main([*bad, "--phantoms", "arch1", "--episodes", "1", "--max-steps", "1"])


def test_force_scaling_definitions_by_hand_and_a_scaled_catheter() -> None:
    """scripts/force_scaling.py: each force definition on three steps by hand (contacts [1, 3] N, none, [5] N),
    and one short episode per scaling: the scaled parameters reach the model, and a weaker slider presses the
    wall less (the slider's push sets the contact forces)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import force_scaling as fs

    got = fs.episode_forces([np.array([1.0, 3.0]), np.zeros(0), np.array([5.0])], 0.012)
    assert got["sum_mean"] == 3.0  # (4 + 0 + 5) / 3 steps
    assert got["per_contact_step"] == 3.5  # (2 + 5) / 2 steps with contacts
    assert got["per_contact_all"] == 3.0  # (1 + 3 + 5) / 3 contacts
    assert got["max"] == 5.0 and got["contacts_per_step"] == 1.0 and got["steps_with_contact"] == 2 / 3
    np.testing.assert_allclose(got["seconds"], 0.036)
    assert fs.episode_forces([], 0.012)["sum_mean"] == 0.0

    kw = dict(episodes=1, max_steps=60, sim="nofluid_stiff")
    base = fs.run_scenario("arch1", (1.0, 0.0), 1.0, 1.0, 1.0, **kw)
    weak = fs.run_scenario("arch1", (1.0, 0.0), 0.5, 0.0, 0.1, **kw)
    assert (weak["stiffness_link1"], weak["rotator_gear"], weak["slider_kv"]) == (10.0, 0.0, 0.5)
    assert base["mean"]["sum_mean"] > 0 and weak["mean"]["sum_mean"] < 0.5 * base["mean"]["sum_mean"]
    assert len(base["per_episode"]) == 1 and base["diverged"] == 0
