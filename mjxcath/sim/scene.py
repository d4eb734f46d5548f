"""Scene assembly: catheter + phantom + top camera + target sites -> one ``mujoco.MjModel``."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjxcath.sim.catheter import WALL_CONAFFINITY, CatheterConfig, add_catheter
from mjxcath.sim.phantoms.base import Phantom
from mjxcath.sim.physics import PhysicsConfig

_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_JACOBIANS = {
    "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
    "dense": mujoco.mjtJacobian.mjJAC_DENSE,
    "auto": mujoco.mjtJacobian.mjJAC_AUTO,
}
_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    "mesh": mujoco.mjtGeom.mjGEOM_MESH,
}
WALL_GROUP = 3
VISUAL_GROUP = 1


@dataclasses.dataclass(frozen=True)
class Scene:
    """A compiled scene and the indices the env needs (all precomputed once)."""

    model: mujoco.MjModel
    catheter: CatheterConfig
    phantom: Phantom
    physics: PhysicsConfig
    head_site: int
    target_sites: dict[str, int]
    catheter_geoms: np.ndarray
    wall_geoms: np.ndarray
    mount_mocap: int
    slider_qpos: int
    rotator_qpos: int
    camera: int
    spec: mujoco.MjSpec | None = dataclasses.field(default=None, repr=False, compare=False)
    """The spec the model was compiled from (``spec.to_xml()`` gives the scene's MJCF)."""


def view_camera_pos(lo: np.ndarray, hi: np.ndarray, fovy: float) -> np.ndarray:
    """A top camera (looking down -z, field of view ``fovy`` degrees) above the box ``lo``-``hi``, high enough
    for the box's whole x-y extent to fit the view."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)[:2].max() * 1.08
    height = half / np.tan(np.deg2rad(fovy) / 2)
    return np.array([centre[0], centre[1], hi[2] + height])


def default_camera_pos(phantom: Phantom) -> np.ndarray:
    """The phantom's ``camera_pos``, else a top camera over its visual mesh (``view_camera_pos``)."""
    if phantom.camera_pos is not None:
        return np.asarray(phantom.camera_pos, float)
    v = phantom.visual_vertices
    return view_camera_pos(v.min(axis=0), v.max(axis=0), phantom.camera_fovy)


def add_phantom_visual(
    spec: mujoco.MjSpec,
    phantom: Phantom,
    group: int = VISUAL_GROUP,
    rgba: tuple[float, ...] = (0.85, 0.75, 0.75, 0.6),
    target_rgba: tuple[float, ...] = (0.0, 1.0, 0.0, 0.6),
) -> None:
    """Add the phantom's visual mesh as the geom ``phantom_visual`` (no contacts, geom group ``group``) and one
    site per target, named after it, to the world body of ``spec``."""
    spec.add_mesh(
        name="phantom_visual_mesh",
        uservert=np.asarray(phantom.visual_vertices, float).ravel(),
        userface=np.asarray(phantom.visual_faces, np.int32).ravel(),
    )
    spec.worldbody.add_geom(
        name="phantom_visual",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="phantom_visual_mesh",
        contype=0,
        conaffinity=0,
        group=group,
        rgba=list(rgba),
    )
    for name, pos in phantom.targets.items():
        spec.worldbody.add_site(
            name=name, pos=np.asarray(pos, float), size=[0.002, 0, 0], rgba=list(target_rgba)
        )


def build_scene(catheter: CatheterConfig, phantom: Phantom, physics: PhysicsConfig) -> Scene:
    """Compile catheter, phantom walls and visual mesh, camera and target sites into one model."""
    spec = mujoco.MjSpec()
    spec.modelname = f"mjxcath_{phantom.name}"
    spec.compiler.degree = False
    o = spec.option
    o.timestep = physics.timestep
    o.integrator = _INTEGRATORS[physics.integrator]
    if not physics.eulerdamp:
        o.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    o.solver = _SOLVERS[physics.solver]
    o.iterations = physics.iterations
    o.ls_iterations = physics.ls_iterations
    o.tolerance = physics.tolerance
    o.cone = _CONES[physics.cone]
    o.jacobian = _JACOBIANS[physics.jacobian]
    o.gravity = np.asarray(physics.gravity, float)
    o.density = physics.fluid_density
    o.viscosity = physics.fluid_viscosity
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640

    direction = np.asarray(phantom.insertion_dir, float)
    base_pos = np.asarray(phantom.insertion_pos, float) - direction * catheter.length
    add_catheter(spec, catheter, base_pos, direction)

    for name, verts in phantom.meshes.items():
        spec.add_mesh(name=name, uservert=np.asarray(verts, float).ravel())
    k = 0
    for block in phantom.walls:
        for i in range(len(block)):
            g = spec.worldbody.add_geom(
                name=f"wall_{k}",
                type=_GEOM_TYPES[block.type],
                size=block.size[i],
                pos=block.pos[i],
                quat=block.quat[i],
                contype=0,
                conaffinity=WALL_CONAFFINITY,
                condim=physics.condim,
                margin=physics.wall_margin,
                group=WALL_GROUP,
                rgba=[0.8, 0.3, 0.3, 0.0],
            )
            if block.type == "mesh":
                g.meshname = block.mesh[i]
            if physics.wall_solref is not None or physics.wall_solimp is not None:
                g.priority = 1  # the wall's solref/solimp decide its contacts (no mixing with the wire's)
                if physics.wall_solref is not None:
                    g.solref = np.asarray(physics.wall_solref, float)
                if physics.wall_solimp is not None:
                    g.solimp = np.asarray(physics.wall_solimp, float)
            k += 1
    add_phantom_visual(spec, phantom)
    cam = spec.worldbody.add_camera(name="top_camera")
    cam.pos = default_camera_pos(phantom)
    cam.quat = [1.0, 0.0, 0.0, 0.0]
    cam.fovy = phantom.camera_fovy
    spec.worldbody.add_light(pos=list(cam.pos), dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)

    try:
        model = spec.compile()
    except ValueError as e:  # mujoco raises ValueError on compile errors
        raise ValueError(f"could not compile the scene for phantom {phantom.name!r}: {e}") from e

    def gid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    n_links = catheter.total_links
    cath = np.array([gid(f"cath_geom{i:03d}") for i in range(n_links)], dtype=np.int32)
    walls = np.arange(gid("wall_0"), gid("wall_0") + k, dtype=np.int32) if k else np.zeros(0, np.int32)
    mount_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "catheter_mount")
    return Scene(
        model=model,
        catheter=catheter,
        phantom=phantom,
        physics=physics,
        head_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "head"),
        target_sites={t: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, t) for t in phantom.targets},
        catheter_geoms=cath,
        wall_geoms=walls,
        mount_mocap=int(model.body_mocapid[mount_body]),
        slider_qpos=int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "slider")]),
        rotator_qpos=int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "rotator")]),
        camera=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top_camera"),
        spec=spec,
    )
