"""Small shared builders for the tests (cheap scenes that compile fast on CPU)."""

from __future__ import annotations

import functools

import mujoco
import numpy as np

import mjxcath
from mjxcath.sim.phantoms import Phantom, TubeParams, make_tube
from mjxcath.sim.scene import add_phantom_visual


@functools.cache
def small_tube():
    """The test tube with fewer, coarser staves: fewer collision candidates, faster impl="jax" compiles."""
    return make_tube(TubeParams(n_around=8, spacing=0.012, stave_radius=0.002))


#: The paper's env: no initial rotation, eq. (1) alone, one image, the wire at its physical width.
PAPER_ENV = dict(initial_rotation=0.0, shaping=0.0, proprio=False, min_wire_px=0.0)


def tiny_env(impl: str = "c", **overrides) -> mjxcath.CatheterNavigation:
    """Tiny catheter (8 links, the ``tiny`` sim preset: CathSim options without fluid) in the small tube, with the
    paper's env options (``PAPER_ENV``) unless overridden."""
    kw = dict(impl=impl, sim="tiny", phantom_obj=small_tube(), **PAPER_ENV)
    kw.update(overrides)
    return mjxcath.make("navigate", **kw)


def tiny_jax_env(**overrides) -> mjxcath.CatheterNavigation:
    """``tiny_env`` under MJX ``impl="jax"``."""
    return tiny_env("jax", **overrides)


def poison_qvel(env: mjxcath.CatheterNavigation, data, index: int):
    """Batched physics state ``data`` with env ``index``'s joint velocities set to NaN (any backend)."""
    if env.impl == "c":
        import jax.numpy as jnp

        state = np.array(data.state)
        f64 = state.view(np.float64)
        nq = env.mj_model.nq
        f64[index, 1 + nq : 1 + nq + env.mj_model.nv] = np.nan  # mjSTATE_FULLPHYSICS: time, qpos, qvel, ...
        return data.replace(state=jnp.asarray(state))
    return data.replace(qvel=data.qvel.at[index].set(np.nan))


def build_render_test_scene(
    phantom: Phantom | None = None,
    num_links: int = 30,
    camera_pos: tuple[float, float, float] = (-0.01, 0.03, 0.2),
    fovy: float = 45.0,
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    radius: float = 0.0005,
    half_length: float = 0.00075,
    pitch: float = 0.002,
) -> mujoco.MjModel:
    """A small stand-alone scene with the project's naming, for render tests and comparisons.

    ``top_camera`` (identity orientation, looking down -z), the phantom's visual mesh as ``phantom_visual``
    (contype/conaffinity 0), a chain of ``num_links`` capsules ``cath_geom000..`` along +y from ``base_pos``
    (two hinges, x and y, per link), the ``head`` site at the last capsule's centre and one site per target.
    """
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.worldbody.add_camera(name="top_camera", pos=list(camera_pos), fovy=fovy)
    if phantom is not None:  # geom group 0 and MuJoCo's default site colour
        add_phantom_visual(
            spec, phantom, group=0, rgba=(0.8, 0.3, 0.3, 1.0), target_rgba=(0.5, 0.5, 0.5, 1.0)
        )
    parent = spec.worldbody.add_body(
        name="catheter_mount", pos=list(base_pos), quat=[0.5**0.5, -(0.5**0.5), 0, 0]
    )
    for i in range(num_links):
        body = parent.add_body(name=f"cath_link{i:03d}", pos=[0, 0, 0 if i == 0 else pitch])
        if i > 0:
            for ax in ([1.0, 0, 0], [0, 1.0, 0]):
                body.add_joint(type=mujoco.mjtJoint.mjJNT_HINGE, axis=ax, pos=[0, 0, -0.5 * pitch])
        body.add_geom(
            name=f"cath_geom{i:03d}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[radius, half_length, 0],
            mass=1e-5,
            rgba=[0.1, 0.1, 0.1, 1.0],
        )
        if i == num_links - 1:
            body.add_site(name="head", pos=[0, 0, 0], size=[radius, 0, 0])
        parent = body
    return spec.compile()
