"""Recorded open-loop action sequences reach the BCA target (MuJoCo C) without the head leaving the lumen."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

import mjxcath.phantoms.arch  # noqa: F401  (registers the arches)
from mjxcath.phantoms import get_phantom
from mjxcath.presets import get_sim_preset
from mjxcath.scene import build_scene

DATA = Path(__file__).resolve().parents[1] / "mjxcath" / "phantoms" / "data"
SUCCESS_RADIUS = 0.008
"""The paper's success radius (m)."""


def _outside_lumen(lumen: dict[str, np.ndarray], point: np.ndarray) -> bool:
    """Whether ``point`` (3,) lies outside every lumen tube (rows x, y, z, radius), as the env's metric."""
    for c in lumen.values():
        a, b, r = c[:-1, :3], c[1:, :3], 0.5 * (c[:-1, 3] + c[1:, 3])
        ab = b - a
        t = np.clip(np.sum((point - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-18), 0.0, 1.0)
        if np.any(np.linalg.norm(point - (a + t[:, None] * ab), axis=1) <= r):
            return False
    return True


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
    dist, out = np.zeros(len(actions)), np.zeros(len(actions), bool)
    for t, a in enumerate(actions):
        d.ctrl[:] = a
        for _ in range(phys.substeps):
            mujoco.mj_step(m, d)
        head = d.site_xpos[sc.head_site]
        dist[t] = np.linalg.norm(head - target)
        out[t] = _outside_lumen(phantom.lumen, head)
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
