"""Top-view renderer: exact against its dense reference, and pixel-compatible with MuJoCo's own renderer."""

from __future__ import annotations

import os
from typing import Any

os.environ.setdefault(
    "MUJOCO_GL", "osmesa"
)  # headless GL for mujoco.Renderer (read when the renderer is built)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from helpers import build_render_test_scene, no_offscreen_gl  # noqa: E402

from mjxcath.render import TopViewRenderer, init_stack, stack_frames  # noqa: E402
from mjxcath.render.segmentation import OffscreenGLError, mujoco_segmentation  # noqa: E402
from mjxcath.sim.phantoms.tube import make_tube  # noqa: E402


@pytest.fixture(scope="module")
def tube():
    return make_tube()


@pytest.fixture(scope="module")
def scene(tube) -> mujoco.MjModel:
    """Paper scale: 128 px over ~17 cm, the 1 mm wire is ~0.75 px wide."""
    return build_render_test_scene(tube, num_links=30)


@pytest.fixture(scope="module")
def zoom_scene(tube) -> mujoco.MjModel:
    """Close-up: the wire is ~3 px wide at 256x256."""
    return build_render_test_scene(tube, num_links=30, camera_pos=(0.0, 0.03, 0.12), fovy=40.0)


def _mujoco_segmentation(*args: Any, **kwargs: Any) -> np.ndarray:
    """``mujoco_segmentation``, the test skipped where this machine has no offscreen GL context."""
    try:
        return mujoco_segmentation(*args, **kwargs)
    except OffscreenGLError as e:  # no offscreen GL context on this machine: fail under CI, else skip
        no_offscreen_gl(e)


def _random_pose(model: mujoco.MjModel, rng: np.random.Generator, scale: float = 0.15) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = rng.normal(0.0, scale, model.nq)
    mujoco.mj_forward(model, data)
    return data


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.parametrize("zoom", [False, True])
def test_catheter_mask_matches_mujoco(scene, zoom_scene, zoom):
    model, size = (zoom_scene, 256) if zoom else (scene, 128)
    r = TopViewRenderer(model, width=size, height=size)
    coverage = jax.jit(lambda p, m: r.coverage(r.render_state(p, m)))
    head = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "head")
    rng = np.random.default_rng(1)
    ious = []
    for _ in range(4):
        data = _random_pose(model, rng)
        seg = _mujoco_segmentation(model, data, size, r.geom_ids)
        theirs = np.isin(seg, r.geom_ids)
        ours = np.asarray(coverage(jnp.asarray(data.geom_xpos), jnp.asarray(data.geom_xmat))) > 0.5
        ious.append(_iou(ours, theirs))
        (col, row), _ = r.project(jnp.asarray(data.site_xpos[head]))
        if zoom:  # the head capsule is several pixels wide: compare with MuJoCo's head site sphere
            rows, cols = np.nonzero(_mujoco_segmentation(model, data, size, r.geom_ids, site=head) == head)
            assert len(rows) >= 4
            assert abs(float(col) - (cols.mean() + 0.5)) < 1.0 and abs(float(row) - (rows.mean() + 0.5)) < 1.0
        else:  # sub-pixel wire: the head pixel must touch MuJoCo's catheter pixels (within 1 px)
            i, j = int(np.floor(row)), int(np.floor(col))
            assert theirs[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2].any()
    assert min(ious) >= 0.9, ious


def test_vessel_silhouette_matches_mujoco(scene):
    r = TopViewRenderer(scene)
    vis = mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_GEOM, "phantom_visual")
    data = mujoco.MjData(scene)
    mujoco.mj_forward(scene, data)
    theirs = _mujoco_segmentation(scene, data, 128, np.array([vis])) == vis
    assert theirs.sum() > 500
    assert _iou(r.vessel_mask, theirs) >= 0.95
    # background: lumen light, surroundings dark
    assert r.background[r.vessel_mask].mean() > r.background[~r.vessel_mask].mean() + 50


def _marker_model(size: float) -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.stat.extent = 1.0  # clip planes scale with the extent; a lone tiny sphere would sit beyond zfar
    spec.worldbody.add_camera(name="top_camera", pos=[0.01, -0.02, 0.3], fovy=40.0)
    body = spec.worldbody.add_body(name="marker", mocap=True)
    body.add_geom(name="cath_geom000", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[size, 1e-7, 0])
    return spec.compile()


def test_point_projection_matches_mujoco():
    """Single points: our projection equals the centre of the sphere MuJoCo draws there (sub-pixel)."""
    model = _marker_model(0.01)
    r = TopViewRenderer(model, width=160, height=120)
    rng = np.random.default_rng(2)
    for _ in range(6):
        data = mujoco.MjData(model)
        p = np.array([rng.uniform(-0.1, 0.12), rng.uniform(-0.1, 0.06), rng.uniform(-0.03, 0.05)])
        data.mocap_pos[0] = p
        mujoco.mj_forward(model, data)
        theirs = _mujoco_segmentation(model, data, (120, 160), np.array([0])) == 0
        (col, row), depth = r.project(jnp.asarray(p))
        assert float(depth) > 0
        ours = np.asarray(
            r.coverage(r.render_state(jnp.asarray(data.geom_xpos), jnp.asarray(data.geom_xmat)))
        )
        ours = ours > 0.5
        assert theirs.sum() > 50 and _iou(ours, theirs) >= 0.95
        # (nearly) the same pixels (MuJoCo tessellates the sphere); the projected centre is within the
        # centroid's discretisation error
        rows, cols = np.nonzero(theirs)
        rows_o, cols_o = np.nonzero(ours)
        assert abs(cols.mean() - cols_o.mean()) < 0.1 and abs(rows.mean() - rows_o.mean()) < 0.1
        assert abs(float(col) - (cols.mean() + 0.5)) < 0.25
        assert abs(float(row) - (rows.mean() + 0.5)) < 0.25


def test_projection_conventions(scene):
    """Analytic checks: the view axis hits the image centre; +x is right, +y is up; pixel edges are
    integers."""
    r = TopViewRenderer(scene)
    cam = r.camera
    on_axis = cam.pos - 0.2 * cam.mat[:, 2]
    (col, row), depth = r.project(jnp.asarray(on_axis))
    np.testing.assert_allclose([float(col), float(row), float(depth)], [64.0, 64.0, 0.2], atol=1e-4)
    # a point one pixel right and up of the axis, at depth 0.2: lands exactly on pixel (63, 64) corners
    step = 0.2 / cam.focal
    (col, row), _ = r.project(jnp.asarray(on_axis + step * np.array([1.0, 1.0, 0.0])))
    np.testing.assert_allclose([float(col), float(row)], [65.0, 63.0], atol=1e-3)
    np.testing.assert_allclose(cam.focal, 64.0 / np.tan(np.deg2rad(scene.cam_fovy[0]) / 2), rtol=1e-6)


@pytest.mark.parametrize("kw", [{}, {"antialias": False}, {"min_radius_px": 1.5}])
def test_patch_equals_dense(scene, kw):
    patch = TopViewRenderer(scene, **kw)
    dense = TopViewRenderer(scene, method="dense", **kw)
    rng = np.random.default_rng(3)
    for _ in range(2):
        data = _random_pose(scene, rng, scale=0.3)
        rs = patch.render_state(jnp.asarray(data.geom_xpos), jnp.asarray(data.geom_xmat))
        a, b = np.asarray(jax.jit(patch.coverage)(rs)), np.asarray(jax.jit(dense.coverage)(rs))
        assert a.max() > 0.5
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_image_jit_vmap_and_levels(scene, tube):
    r = TopViewRenderer(scene, tube)
    rng = np.random.default_rng(4)
    datas = [_random_pose(scene, rng) for _ in range(3)]
    xpos = jnp.asarray(np.stack([d.geom_xpos for d in datas]))
    xmat = jnp.asarray(np.stack([d.geom_xmat for d in datas]))
    states = jax.jit(jax.vmap(r.render_state))(xpos, xmat)
    assert states.shape == (3, r.num_capsules, 6) and states.dtype == jnp.float16
    target = jnp.asarray(tube.targets["branch"], jnp.float32)
    imgs = jax.jit(jax.vmap(lambda s: r.draw(s, target)))(states)
    assert imgs.shape == (3, 128, 128) and imgs.dtype == jnp.uint8
    direct = jax.jit(r.__call__)(xpos[0], xmat[0], target)
    np.testing.assert_array_equal(np.asarray(direct), np.asarray(imgs[0]))
    img = np.asarray(imgs[0]).astype(int)
    # catheter pixels darker than the lumen; target marker bright at its projected pixel
    cov = np.asarray(r.coverage(states[0]))
    assert img[cov > 0.8].max() < r.config.surround_level
    (col, row), _ = r.project(target)
    assert img[int(row), int(col)] == 255
    no_target = np.asarray(r.draw(states[0]))
    assert no_target[int(row), int(col)] < 255


def test_stack_frames():
    a = jnp.full((2, 4, 4), 1, jnp.uint8)
    stack = init_stack(a, 3)
    assert stack.shape == (2, 4, 4, 3)
    stack = stack_frames(stack, jnp.full((2, 4, 4), 7, jnp.uint8))
    np.testing.assert_array_equal(np.asarray(stack[0, 0, 0]), [1, 1, 7])
    stack = stack_frames(stack, jnp.full((2, 4, 4), 9, jnp.uint8))
    np.testing.assert_array_equal(np.asarray(stack[1, 3, 3]), [1, 7, 9])


def test_lead_scene_renders_like_mujoco():
    """On the project's own scene (``build_scene`` with the ``tube`` phantom) if it is available."""
    import mjxcath.sim.scene as scene_mod
    from mjxcath.sim.catheter import tiny
    from mjxcath.sim.physics import PhysicsConfig

    sc = scene_mod.build_scene(tiny(num_links=20), make_tube(), PhysicsConfig())
    model = sc.model
    r = TopViewRenderer(model, sc.phantom, catheter_geoms=sc.catheter_geoms)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    vis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "phantom_visual")
    seg_v = _mujoco_segmentation(model, data, 128, np.array([vis]))
    assert _iou(r.vessel_mask, seg_v == vis) >= 0.95
    seg_c = _mujoco_segmentation(model, data, 128, r.geom_ids)
    ours = (
        np.asarray(r.coverage(r.render_state(jnp.asarray(data.geom_xpos), jnp.asarray(data.geom_xmat)))) > 0.5
    )
    theirs = np.isin(seg_c, r.geom_ids)
    assert theirs.sum() > 0 and _iou(ours, theirs) >= 0.9
