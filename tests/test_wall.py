"""The adversarial wall check (mjxcath.sim.fidelity.wall_check) and the wall contact parameters of the scene."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mjxcath
from mjxcath.sim import fidelity
from mjxcath.sim.presets import TRAINING_DEFAULT, get_sim_preset


def test_depth_outside_lumen_side_wall_and_end() -> None:
    # one straight vessel of radius 1 along x from 0 to 2, two segments
    lumen = np.array([[0.0, 0, 0, 1.0], [1.0, 0, 0, 1.0], [2.0, 0, 0, 1.0]])
    phantom = dataclasses.replace(mjxcath.get_phantom("tube"), lumen={"v": lumen})
    segs, rads, term = fidelity.lumen_segments(phantom)
    assert segs.shape == (2, 2, 3) and rads.shape == (2,)
    assert term.tolist() == [[True, False], [False, True]]
    pts = np.array([[0.5, 0.5, 0.0], [1.5, 0.0, 1.5], [2.5, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    depth, past_end = fidelity.depth_outside_lumen(pts, segs, rads, term)
    np.testing.assert_allclose(depth, [-0.5, 0.5, -0.5, -0.7])
    assert past_end.tolist() == [False, False, True, True]
    depth, past_end = fidelity.depth_outside_lumen(np.array([[3.0, 0.0, 0.0]]), segs, rads, term)
    assert depth[0] == pytest.approx(0.0) and past_end[0]


def test_wall_solref_solimp_applied_to_wall_geoms_only() -> None:
    cath, phys = get_sim_preset("nofluid")
    tube = mjxcath.get_phantom("tube")
    default = mjxcath.build_scene(cath, tube, phys).model
    stiff = dataclasses.replace(phys, wall_solref=(0.008, 1.0), wall_solimp=(0.95, 0.96, 0.001, 0.5, 2.0))
    scene = mjxcath.build_scene(cath, tube, stiff)
    m, walls = scene.model, scene.wall_geoms
    np.testing.assert_allclose(m.geom_solref[walls], np.tile([0.008, 1.0], (len(walls), 1)))
    np.testing.assert_allclose(m.geom_solimp[walls, :3], np.tile([0.95, 0.96, 0.001], (len(walls), 1)))
    assert (m.geom_priority[walls] == 1).all() and (m.geom_priority[scene.catheter_geoms] == 0).all()
    # the defaults (and so ``exact`` and the parity tests) are unchanged
    np.testing.assert_allclose(m.geom_solref[scene.catheter_geoms], default.geom_solref[scene.catheter_geoms])
    np.testing.assert_allclose(default.geom_solref[walls], np.tile([0.02, 1.0], (len(walls), 1)))
    assert (default.geom_priority == 0).all()


def _push_rotate(steps: int) -> list[fidelity.ActionSequence]:
    return [s for s in fidelity.make_wall_sequences(steps) if s.name == "push_rot-"]


def test_wall_check_catches_crossing_in_a_bad_preset() -> None:
    # one 12 ms step with the default (MuJoCo-raised 24 ms) contact: full push + rotation goes through the
    # tube's side wall in its bend within ~100 control steps
    res = fidelity.wall_check(["nofluid_dt12"], ["tube"], _push_rotate(120))
    s = res["summary"]["nofluid_dt12"]
    assert not s["holds"]
    assert s["runs_wall"] == 1 and s["steps_wall"] > 5 and s["max_wall_depth_mm"] > 1.0
    assert s["niter_max"] >= 1 and s["ms_per_control_step"] > 0


def test_training_default_holds_the_wall_under_adversarial_pushing() -> None:
    res = fidelity.wall_check([TRAINING_DEFAULT], ["tube"], _push_rotate(120))
    s = res["summary"][TRAINING_DEFAULT]
    assert s["holds"], s
    assert s["steps_outside"] == 0 and not s["diverged"]
    assert s["force_max"] > 1.0  # the sequence does press the wire into the wall
