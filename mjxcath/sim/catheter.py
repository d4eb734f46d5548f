"""Parametric catheter / guidewire model with the paper's push-pull + rotate kinematics.

The wire is a serial chain of rigid capsule links. The proximal (base) link carries two actuated joints: the
``slider`` (push/pull along the wire axis, velocity actuator) and the ``rotator`` (rotation about the wire axis,
torque motor). Every other link hangs from its parent by two passive, spring-loaded hinges (local x and y) placed
``hinge_offset`` behind its centre; the distal ``tip`` links are softer and pre-curved (springref), the first tip
link twisting about its own axis (z) and bending about y. No tip joint is actuated. The default reproduces
CathSim's 2024 guidewire (REFERENCE.md section 2).

Built with ``mujoco.MjSpec`` under a mocap body ``catheter_mount`` whose position is the insertion frame; moving the
mocap (per environment, in ``Data.mocap_pos``) displaces the insertion point without changing the model.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np


@dataclasses.dataclass(frozen=True)
class CatheterConfig:
    """Geometry, joint and actuator parameters of the catheter (SI units)."""

    num_links: int = 80
    """Links of the main body, the base link included."""
    num_tip_links: int = 4
    """Softer, pre-curved distal links."""
    radius: float = 0.0005
    """Capsule radius of every link (diameter 1 mm)."""
    half_length: float = 0.00075
    """Capsule half-length (cylinder part) of every link."""
    pitch: float = 0.002
    """Distance between consecutive link centres (links overlap when pitch < 2 (half_length + radius))."""
    hinge_offset: float = 0.001
    """Hinges sit this far behind the link centre, along the link axis."""
    stiffness: float = 20.0
    """Hinge stiffness of link 1 (N m / rad); link n has ``stiffness * stiffness_decay ** (n - 1)``."""
    stiffness_decay: float = 0.995
    """Geometric decay of the hinge stiffness along the body."""
    damping: float = 0.0
    """Hinge damping of the body links (N m s / rad)."""
    armature: float = 0.05
    """Armature of every joint."""
    tip_stiffness: float = 1.0
    """Hinge stiffness of the tip links."""
    tip_damping: float = 0.5
    """Hinge damping of the tip links."""
    tip_springref: float = np.pi / 12
    """Rest angle of each tip joint (rad): the pre-curved J tip. The wire starts straight and relaxes to it."""
    mass: float = 1e-5
    """Mass of every link body (kg)."""
    density: float = 672.0
    """Density used for the link inertia before the mass is set (kg/m^3)."""
    slider_range: tuple[float, float] = (0.0, 0.2)
    """Insertion range of the slider joint (m)."""
    slider_damping: float = 2.0
    """Damping of the slider joint."""
    rotator_damping: float = 2.0
    """Damping of the rotator joint."""
    slider_kv: float = 5.0
    """Velocity-actuator gain of the slider: steady speed = kv / (kv + damping) * ctrl m/s."""
    slider_force_limit: float = 300.0
    """Force limit of the slider actuator (N)."""
    rotator_gear: float = 40.0
    """Torque-motor gain of the rotator."""
    fluid: bool = True
    """Ellipsoid fluid model on the link geoms (active when the model's fluid density/viscosity are set)."""
    self_collision: bool = True
    """Wire-wire contacts between non-adjacent links."""

    def __post_init__(self) -> None:
        for name in ("num_links",):
            if getattr(self, name) < 2:
                raise ValueError(f"CatheterConfig.{name} must be >= 2 (base link + at least one hinged link)")
        if self.num_tip_links < 0:
            raise ValueError("CatheterConfig.num_tip_links must be >= 0")
        for name in ("radius", "half_length", "pitch", "mass", "armature"):
            if getattr(self, name) <= 0:
                raise ValueError(f"CatheterConfig.{name} must be > 0, got {getattr(self, name)}")

    @property
    def total_links(self) -> int:
        """Body plus tip links."""
        return self.num_links + self.num_tip_links

    @property
    def length(self) -> float:
        """Distance from the base link centre to the head (last link centre)."""
        return (self.total_links - 1) * self.pitch

    @property
    def nv(self) -> int:
        """Degrees of freedom: slider + rotator + two hinges per non-base link."""
        return 2 + 2 * (self.total_links - 1)

    def link_stiffness(self, n: int) -> float:
        """Hinge stiffness of body link ``n`` (1-based; link 0 is the base)."""
        return self.stiffness * self.stiffness_decay ** (n - 1)


def cathsim() -> CatheterConfig:
    """CathSim's 2024 guidewire: 80 links + 4-link pre-curved passive tip, slider + rotator at the base."""
    return CatheterConfig()


def tiny(num_links: int = 6, num_tip_links: int = 2, **overrides) -> CatheterConfig:
    """A short wire with the same link geometry, for fast CPU tests."""
    return dataclasses.replace(
        CatheterConfig(), num_links=num_links, num_tip_links=num_tip_links, **overrides
    )


CATHETER_PRESETS = {"cathsim": cathsim, "tiny": tiny}

# contact bits: the wire collides with the wall (conaffinity 1) and, if enabled, with itself (bit 2)
WIRE_CONTYPE = 1 | 2
WALL_CONAFFINITY = 1


def quat_z_to(direction: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) rotating local +z onto ``direction``."""
    v = np.asarray(direction, float) / np.linalg.norm(direction)
    w = 1.0 + v[2]
    if w < 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.array([w, -v[1], v[0], 0.0])
    return q / np.linalg.norm(q)


def add_catheter(
    spec: mujoco.MjSpec, cfg: CatheterConfig, base_pos: np.ndarray, direction: np.ndarray
) -> mujoco.MjsBody:
    """Add the catheter to ``spec``: mocap mount at ``base_pos`` with the wire axis along ``direction``.

    Names: bodies ``cath_link000..``, geoms ``cath_geom000..``, joints ``slider``, ``rotator``,
    ``cath_hx###``/``cath_hy###`` (tip twist ``cath_hz###``), site ``head`` at the last link centre, actuators
    ``slider`` and ``rotator``. Returns the mount body.
    """
    mount = spec.worldbody.add_body(name="catheter_mount", mocap=True)
    mount.pos = np.asarray(base_pos, float)
    mount.quat = quat_z_to(direction)
    contype = WIRE_CONTYPE
    conaffinity = 2 if cfg.self_collision else 0
    parent = mount
    for i in range(cfg.total_links):
        body = parent.add_body(name=f"cath_link{i:03d}")
        body.pos = [0.0, 0.0, 0.0 if i == 0 else cfg.pitch]
        body.mass = cfg.mass
        body.ipos = [0, 0, 0]
        # capsule inertia at the given density, then the mass fixed to cfg.mass (scaled inertia)
        r, h = cfg.radius, cfg.half_length
        vol_cyl, vol_sph = np.pi * r * r * 2 * h, 4.0 / 3.0 * np.pi * r**3
        m_geom = cfg.density * (vol_cyl + vol_sph)
        ixx = m_geom * (r * r / 4 + (2 * h) ** 2 / 12) + vol_sph * cfg.density * (0.4 * r * r + h * h)
        izz = m_geom * 0.5 * r * r
        scale = cfg.mass / m_geom
        body.inertia = [ixx * scale, ixx * scale, izz * scale]
        body.explicitinertial = True
        if i == 0:
            lo, hi = cfg.slider_range
            body.add_joint(
                name="slider",
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=[0, 0, 1],
                range=[lo, hi],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=cfg.slider_damping,
                armature=cfg.armature,
            )
            body.add_joint(
                name="rotator",
                type=mujoco.mjtJoint.mjJNT_HINGE,
                axis=[0, 0, 1],
                damping=cfg.rotator_damping,
                armature=cfg.armature,
            )
        else:
            is_tip = i >= cfg.num_links
            stiff = cfg.tip_stiffness if is_tip else cfg.link_stiffness(i)
            damp = cfg.tip_damping if is_tip else cfg.damping
            ref = cfg.tip_springref if is_tip else 0.0
            axes = ("z", "y") if (is_tip and i == cfg.num_links) else ("x", "y")
            for ax in axes:
                body.add_joint(
                    name=f"cath_h{ax}{i:03d}",
                    type=mujoco.mjtJoint.mjJNT_HINGE,
                    axis={"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[ax],
                    pos=[0, 0, -cfg.hinge_offset],
                    stiffness=stiff,
                    damping=damp,
                    armature=cfg.armature,
                    springref=np.rad2deg(ref) if spec.compiler.degree else ref,
                )
        geom = body.add_geom(
            name=f"cath_geom{i:03d}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[cfg.radius, cfg.half_length, 0],
            contype=contype,
            conaffinity=conaffinity,
            condim=1,
            rgba=[0.1, 0.1, 0.1, 1.0],
        )
        if cfg.fluid:
            geom.fluid_ellipsoid = 1.0
        if i == cfg.total_links - 1:
            body.add_site(name="head", pos=[0, 0, 0], size=[cfg.radius, 0, 0], rgba=[1, 0, 0, 1])
        parent = body
    spec.add_actuator(
        name="slider",
        target="slider",
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrlrange=[-1, 1],
        ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        forcerange=[-cfg.slider_force_limit, cfg.slider_force_limit],
        forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
    ).set_to_velocity(kv=cfg.slider_kv)
    spec.add_actuator(
        name="rotator",
        target="rotator",
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrlrange=[-1, 1],
        ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        gear=[cfg.rotator_gear, 0, 0, 0, 0, 0],
    ).set_to_motor()
    return mount
