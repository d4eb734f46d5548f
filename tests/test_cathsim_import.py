"""CathSim phantom folder import, on a small synthetic folder written into tmp_path."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import mjxcath
from mjxcath.sim.catheter import tiny
from mjxcath.sim.phantoms.cathsim_import import load_cathsim_phantom, read_stl, write_stl
from mjxcath.sim.phantoms.geometry import arc, tube_mesh
from mjxcath.sim.physics import get_physics
from mjxcath.sim.scene import build_scene

# the 12 triangles of a box with corners 0..7 (bit k of the index: +extent along axis k)
_BOX_FACES = np.array(
    [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4]]
    + [[2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]]
)


def _hull_boxes(centerline: np.ndarray, radius: float, n_around: int) -> list[np.ndarray]:
    """(8, 3) corner sets of thin boxes tiling the wall of a tube (one per ring segment and angle)."""
    d = np.gradient(centerline, axis=0)
    t = d / np.linalg.norm(d, axis=1, keepdims=True)
    z = np.array([0.0, 0.0, 1.0])
    boxes = []
    for i in range(len(centerline) - 1):
        n = np.cross(t[i], z)
        n /= np.linalg.norm(n)
        b = np.cross(t[i], n)
        for j in range(n_around):
            a0, a1 = 2 * np.pi * j / n_around, 2 * np.pi * (j + 1.2) / n_around
            corners = []
            for k in range(8):
                ang = a1 if k & 1 else a0
                r = radius + (0.002 if k & 2 else 0.0)
                p = centerline[i + 1] if k & 4 else centerline[i]
                corners.append(p + r * (np.cos(ang) * n + np.sin(ang) * b))
            boxes.append(np.asarray(corners))
    return boxes


def _write_folder(root, name: str = "phantomx") -> dict:
    """A CathSim-format folder: bent tube of box hulls, visual.stl, xml with body offset and two sites."""
    line = np.concatenate(
        [
            np.stack([np.zeros(4), np.linspace(0.0, 0.03, 4), np.zeros(4)], axis=1),
            arc(
                np.array([-0.03, 0.03, 0.0]), np.array([0.0, 0.03, 0.0]), np.array([0, 0, 1.0]), np.pi / 2, 4
            )[1:],
        ]
    )
    boxes = _hull_boxes(line, 0.01, 6)
    mdir = root / "meshes" / name
    mdir.mkdir(parents=True)
    for i, c in enumerate(boxes):
        write_stl(mdir / f"hull_{i}.stl", c, _BOX_FACES)
    vis_v, vis_f = tube_mesh(line, np.full(len(line), 0.01), 12)
    write_stl(mdir / "visual.stl", vis_v, vis_f)
    body_pos = np.array([0.001, -0.002, 0.0005])
    assets = "\n".join(f'    <mesh name="hull_{i}" file="{name}/hull_{i}.stl"/>' for i in range(len(boxes)))
    geoms = "\n".join(f'      <geom type="mesh" mesh="hull_{i}" margin="0.004"/>' for i in range(len(boxes)))
    xml = f"""<mujoco model="{name}">
  <compiler meshdir="meshes"/>
  <asset>
    <mesh name="visual" file="{name}/visual.stl"/>
{assets}
  </asset>
  <worldbody>
    <body name="phantom" pos="{body_pos[0]} {body_pos[1]} {body_pos[2]}">
      <geom type="mesh" mesh="visual" contype="0" conaffinity="0"/>
{geoms}
    </body>
    <site name="bca" pos="-0.03 0.055 0.0"/>
    <site name="lcca" pos="-0.02 0.05 0.001"/>
  </worldbody>
</mujoco>
"""
    (root / f"{name}.xml").write_text(xml)
    return dict(boxes=boxes, body_pos=body_pos, visual=(vis_v, vis_f))


def test_stl_roundtrip_binary_and_ascii(tmp_path) -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    write_stl(tmp_path / "t.stl", v, f)
    assert (tmp_path / "t.stl").stat().st_size == 84 + 50 * 4
    rv, rf = read_stl(tmp_path / "t.stl")
    np.testing.assert_allclose(rv[rf], v[f], atol=1e-7)
    lines = ["solid t"]
    for tri in v[f]:
        lines += ["facet normal 0 0 0", "outer loop"] + [f"vertex {a} {b} {c}" for a, b, c in tri]
        lines += ["endloop", "endfacet"]
    (tmp_path / "a.stl").write_text("\n".join(lines + ["endsolid t"]))
    av, af = read_stl(tmp_path / "a.stl")
    np.testing.assert_allclose(av[af], v[f], atol=1e-12)
    (tmp_path / "bad.stl").write_bytes(b"\x00" * 90)
    with pytest.raises(ValueError, match="neither a binary STL"):
        read_stl(tmp_path / "bad.stl")


def test_load_synthetic_cathsim_folder(tmp_path) -> None:
    info = _write_folder(tmp_path)
    ph = load_cathsim_phantom(tmp_path, "phantomx")
    (walls,) = ph.walls
    assert walls.type == "mesh" and len(walls) == len(info["boxes"]) == len(ph.meshes)
    assert ph.requires_impl == ("warp", "c")
    np.testing.assert_allclose(ph.insertion_pos, [0.0, 0.0185, 0.0])
    np.testing.assert_allclose(ph.insertion_dir, [0.0, 1.0, 0.0])
    assert list(ph.targets) == ["bca", "lcca"]
    np.testing.assert_allclose(ph.targets["bca"], [-0.03, 0.055, 0.0])
    # hull vertices come back in the world frame: centred mesh + geom pos + the body offset
    for i in (0, 7, len(info["boxes"]) - 1):
        got = ph.meshes[walls.mesh[i]] + walls.pos[i]
        want = info["boxes"][i] + info["body_pos"]
        np.testing.assert_allclose(np.sort(got, axis=0), np.sort(want, axis=0), atol=1e-6)
        np.testing.assert_allclose(ph.meshes[walls.mesh[i]].mean(axis=0), 0.0, atol=1e-12)
    # the visual mesh is visual.stl (not the hulls), moved by the body offset
    assert len(ph.visual_faces) == len(info["visual"][1])
    np.testing.assert_allclose(
        ph.visual_vertices.min(axis=0), info["visual"][0].min(axis=0) + info["body_pos"], atol=1e-6
    )
    # insertion override
    ph2 = load_cathsim_phantom(tmp_path, "phantomx", insertion_pos=(0, 0.01, 0), insertion_dir=(0, 2.0, 0))
    np.testing.assert_allclose(ph2.insertion_dir, [0, 1, 0])


def test_scene_places_the_hulls_where_the_files_say(tmp_path) -> None:
    info = _write_folder(tmp_path)
    ph = load_cathsim_phantom(tmp_path, "phantomx")
    sc = build_scene(tiny(), ph, get_physics("cathsim"))
    m, d = sc.model, mujoco.MjData(sc.model)
    mujoco.mj_forward(m, d)
    for i in (0, 5, len(info["boxes"]) - 1):
        g = sc.wall_geoms[i]
        mid = m.geom_dataid[g]
        adr, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        world = m.mesh_vert[adr : adr + n] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        want = info["boxes"][i] + info["body_pos"]
        np.testing.assert_allclose(np.sort(world, axis=0), np.sort(want, axis=0), atol=1e-5)


def test_jax_impl_is_refused_with_a_clear_error(tmp_path) -> None:
    _write_folder(tmp_path)
    ph = load_cathsim_phantom(tmp_path, "phantomx")
    with pytest.raises(ValueError, match="warp"):
        mjxcath.make("navigate", phantom_obj=ph, impl="jax", sim="tiny")


def test_missing_files_give_clear_errors(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="nophantom.xml"):
        load_cathsim_phantom(tmp_path, "nophantom")
    _write_folder(tmp_path)
    (tmp_path / "meshes" / "phantomx" / "hull_3.stl").unlink()
    with pytest.raises(FileNotFoundError, match="hull_3"):
        load_cathsim_phantom(tmp_path, "phantomx")


def test_a_missing_visual_mesh_falls_back_to_the_hulls(tmp_path) -> None:
    """CathSim folders often come without ``visual.stl``: the lumen surface is then the hulls' triangles."""
    info = _write_folder(tmp_path)
    (tmp_path / "meshes" / "phantomx" / "visual.stl").unlink()
    ph = load_cathsim_phantom(tmp_path, "phantomx")
    assert len(ph.visual_faces) == len(info["boxes"]) * len(_BOX_FACES)
    corners = np.concatenate(info["boxes"]) + info["body_pos"]
    np.testing.assert_allclose(ph.visual_vertices.min(axis=0), corners.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(ph.visual_vertices.max(axis=0), corners.max(axis=0), atol=1e-6)


def test_a_phantom_file_path_works_wherever_a_phantom_name_does(tmp_path) -> None:
    """``--env.phantom PATH/phantomN.xml``: the option check takes it, the env builds on MuJoCo C and steps; a
    path that is not there is refused by name."""
    from mjxcath.cli import checks
    from mjxcath.envs import NavConfig

    _write_folder(tmp_path)
    xml = str(tmp_path / "phantomx.xml")
    checks.check_env(NavConfig(phantom=xml, target="lcca", sim="tiny"))
    env = mjxcath.make("navigate", phantom=xml, sim="tiny", impl="c", obs_type="state", shaping=0.0)
    assert env.target_name == "bca" and env.impl == "c"
    state = env.step(env.reset(jax.random.PRNGKey(0)), jnp.array([1.0, 0.0]))
    assert np.isfinite(float(state.reward)) and np.all(np.isfinite(np.asarray(state.obs)))
    with pytest.raises(ValueError, match=r"--env.phantom '.*nothere.xml': no such CathSim phantom file"):
        checks.check_env(NavConfig(phantom=str(tmp_path / "nothere.xml")))
    with pytest.raises(ValueError, match="or a CathSim phantom file PATH/phantomN.xml"):
        checks.check_env(NavConfig(phantom="nowhere"))
