"""Procedural aortic arches: lumen and centerlines, room for the catheter, closed walls, arch types."""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np
import pytest

from mjxcath.sim.catheter import cathsim
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.phantoms.arch import (
    ARCH1,
    ARCH2,
    ARCH3,
    CATHETER_RADIUS,
    WALL_MARGIN,
    arch_measures,
    arch_segments,
    make_arch,
    sample_arch_params,
    validate_arch,
)
from mjxcath.sim.phantoms.geometry import (
    capsule_ends,
    distance_to_capsules_near,
    inside_lumen,
    resample_polyline,
    resample_segment,
    rings,
    wall_midsurface_samples,
)
from mjxcath.sim.physics import get_physics
from mjxcath.sim.scene import build_scene

PRESETS = {"arch1": ARCH1, "arch2": ARCH2}


@functools.cache
def _phantom(name: str):
    return make_arch(PRESETS[name], name=name)


def _in_union(x: np.ndarray, params) -> np.ndarray:
    inside = np.zeros(len(x), bool)
    for pts, rad in arch_segments(params).values():
        inside |= inside_lumen(x, pts, rad)
    return inside


def _staves(ph) -> tuple[np.ndarray, np.ndarray]:
    (walls,) = ph.walls
    assert walls.type == "capsule"
    return capsule_ends(walls), walls.size[:, 0]


@pytest.mark.parametrize("name", ["arch1", "arch2"])
def test_centerlines_inside_lumen_and_reach_targets(name: str) -> None:
    ph = _phantom(name)
    assert list(ph.targets) == ["bca", "lcca", "lsa"]  # bca first: the env's default target
    for target in ("bca", "lcca", "lsa"):
        cl = ph.centerlines[target]
        assert cl.shape[1] == 4
        np.testing.assert_allclose(cl[0, :3], ph.insertion_pos, atol=1e-9)
        np.testing.assert_allclose(cl[-1, :3], ph.targets[target], atol=1e-9)
        x = resample_polyline(cl[:, :3], 0.001)
        assert _in_union(x, PRESETS[name]).all()


@pytest.mark.parametrize("name", ["arch1", "arch2"])
def test_points_beyond_the_wall_are_outside(name: str) -> None:
    p = PRESETS[name]
    segs = arch_segments(p)
    ends, rad = _staves(_phantom(name))
    beyond = 2 * p.stave_radius + 0.001
    for seg, (pts, r) in segs.items():
        pts, r = resample_segment(pts, r, 0.004)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        body = arc < arc[-1] - r.max() - 0.004  # leave out the closing dome (its shell is not radial)
        x = rings(pts[body], r[body] + beyond, 24).reshape(-1, 3)
        others = [v for k, v in segs.items() if k != seg]
        keep = np.ones(len(x), bool)
        for opts, orad in others:  # points of the shell that lie in another vessel are not "outside"
            keep &= ~inside_lumen(x, opts, orad + beyond + 0.001)
        x = x[keep]
        assert len(x) > 0
        assert not _in_union(x, p).any()
        # and no stave reaches there: the staves lie between the lumen and this shell
        assert (distance_to_capsules_near(x, ends, rad, 0.01) > -1e-9).all()


@pytest.mark.parametrize("name", ["arch1", "arch2"])
@pytest.mark.parametrize("target", ["bca", "lcca", "lsa"])
def test_catheter_plus_margin_fits_along_every_centerline(name: str, target: str) -> None:
    ph = _phantom(name)
    ends, rad = _staves(ph)
    x = resample_polyline(ph.centerlines[target][:, :3], 0.0005)
    clearance = distance_to_capsules_near(x, ends, rad, 0.02)
    assert clearance.min() > CATHETER_RADIUS + WALL_MARGIN


@pytest.mark.parametrize("name", ["arch1", "arch2"])
def test_walls_leave_no_gap_for_the_catheter(name: str) -> None:
    """Every mid-surface point of the wall is within 0.5 mm (catheter radius) of a stave, sampling
    included."""
    p = PRESETS[name]
    ends, rad = _staves(_phantom(name))
    step = 0.001
    segs = {k: resample_segment(a, b, p.spacing) for k, (a, b) in arch_segments(p).items()}
    x = wall_midsurface_samples(segs, p.stave_radius, step)
    worst = distance_to_capsules_near(x, ends, rad, 0.003).max()
    assert worst + step / np.sqrt(2) < CATHETER_RADIUS
    # the check is sensitive: removing a few staves opens a hole it detects
    holed = distance_to_capsules_near(x, ends[::3], rad[::3], 0.003).max()
    assert holed > CATHETER_RADIUS


def test_geom_counts_are_bounded() -> None:
    for name in PRESETS:
        assert 500 < _phantom(name).num_wall_geoms < 2500
    assert make_arch(ARCH3).num_wall_geoms < 2500


def test_arch_types_of_presets() -> None:
    for params, kind in ((ARCH1, 1), (ARCH2, 2), (ARCH3, 3)):
        m = arch_measures(params)
        assert m.arch_type == kind and m.arch_type_by_diameters == kind
        assert m.outer_top > m.inner_top
    m1, m2 = arch_measures(ARCH1), arch_measures(ARCH2)
    assert m1.drop < m1.lcca_diameter <= m2.drop < m2.outer_top - m2.inner_top


def test_branch_order_along_the_route() -> None:
    """From the insertion point the route to the BCA passes the LSA and the LCCA ostia first."""
    for name in PRESETS:
        ph = _phantom(name)
        cl = ph.centerlines["bca"][:, :3]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cl, axis=0), axis=1))])
        segs = arch_segments(PRESETS[name])
        first = {}
        for b in ("lsa", "lcca"):
            start = segs[b][0][0]  # the branch centerline starts on the aortic centerline at its ostium
            near = np.linalg.norm(cl - start, axis=1)
            assert near.min() < 0.001
            first[b] = s[np.argmin(near)]
        assert first["lsa"] < first["lcca"] < s[-1]


def test_deterministic() -> None:
    a, b = make_arch(ARCH2), make_arch(ARCH2)
    for x, y in ((a.walls[0].pos, b.walls[0].pos), (a.walls[0].quat, b.walls[0].quat)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.visual_vertices, b.visual_vertices)
    for k in a.targets:
        np.testing.assert_array_equal(a.targets[k], b.targets[k])


@pytest.mark.parametrize("kind", [1, 2, 3])
def test_sampler_yields_valid_arches_of_each_type(kind: int) -> None:
    rng = np.random.default_rng(kind)
    draws = [sample_arch_params(rng, types=(kind,)) for _ in range(3)]
    for p in draws:
        assert validate_arch(p) == []
        m = arch_measures(p)
        assert m.arch_type == kind and m.arch_type_by_diameters == kind
    assert draws[0] != draws[1]
    assert sample_arch_params(np.random.default_rng(7)) == sample_arch_params(np.random.default_rng(7))
    ph = make_arch(draws[0])
    ends, rad = _staves(ph)
    x = resample_polyline(ph.centerlines["bca"][:, :3], 0.001)
    assert distance_to_capsules_near(x, ends, rad, 0.02).min() > CATHETER_RADIUS + WALL_MARGIN


def test_invalid_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="lcca lumen radius"):
        make_arch(dataclasses.replace(ARCH1, r_lcca=0.002))
    with pytest.raises(ValueError, match="bends too tightly"):
        make_arch(dataclasses.replace(ARCH1, arch_width=0.025))
    with pytest.raises(ValueError, match="branch origins"):
        make_arch(dataclasses.replace(ARCH1, lsa_at=100.0))


def test_registered_and_overridable() -> None:
    ph = get_phantom("arch1")
    assert ph.name == "arch1" and ph.requires_impl is None
    big = get_phantom("arch2", scale=2.0)
    assert big.visual_vertices[:, 0].min() < get_phantom("arch2").visual_vertices[:, 0].min()


def test_pushed_catheter_stays_in_the_lumen() -> None:
    """MuJoCo C, full CathSim wire without fluid: pushing for 0.6 s keeps every link inside the vessel."""
    ph = _phantom("arch1")
    phys = get_physics("cathsim_nofluid")
    sc = build_scene(cathsim(), ph, phys)
    m, d = sc.model, mujoco.MjData(sc.model)
    mujoco.mj_forward(m, d)
    for _ in range(50):
        d.ctrl[:] = [1.0, 0.3]
        for _ in range(phys.substeps):
            mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    assert d.qpos[sc.slider_qpos] > 0.03  # it did advance
    links = d.geom_xpos[sc.catheter_geoms]
    inside = links[links[:, 1] > ph.insertion_pos[1] - 0.02]  # the part that is in the phantom
    assert len(inside) > 10 and _in_union(inside, ARCH1).all()
