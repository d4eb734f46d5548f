"""Physics presets (MuJoCo options) and the check of which MJX backend can run them."""

from __future__ import annotations

import dataclasses
from typing import Literal

Impl = Literal["c", "jax", "warp"]
IMPLS: tuple[str, ...] = ("c", "jax", "warp")
MassMatrix = Literal["auto", "sparse", "dense_tile"]
MASS_MATRIX_OPTIONS: tuple[str, ...] = ("auto", "sparse", "dense_tile")


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Simulation options of a scene (SI units)."""

    timestep: float = 0.004
    """Physics step (s)."""
    substeps: int = 3
    """Physics steps per control step; the same control is applied on each."""
    integrator: Literal["euler", "implicitfast", "implicit", "rk4"] = "implicitfast"
    """MuJoCo integrator."""
    solver: Literal["newton", "cg"] = "newton"
    """Constraint solver."""
    iterations: int = 100
    """Solver iterations (cap)."""
    ls_iterations: int = 50
    """Line-search iterations."""
    tolerance: float = 1e-8
    """Solver tolerance."""
    cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    """Friction cone (irrelevant for condim 1 but part of CathSim's options)."""
    jacobian: Literal["sparse", "dense", "auto"] = "sparse"
    """Constraint Jacobian storage. MuJoCo Warp (``impl="warp"``) refuses ``dense`` beyond 60 DOFs (the CathSim
    wire has 168, ``links42`` 84) and takes ``auto`` as ``sparse`` beyond 32."""
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    """Gravity (m/s^2)."""
    fluid_density: float = 1055.0
    """Blood density (kg/m^3) for the ellipsoid fluid model; 0 disables fluid forces."""
    fluid_viscosity: float = 0.004
    """Blood viscosity (Pa s)."""
    wall_margin: float = 0.004
    """Contact margin of the vessel wall geoms (m): contacts act within this distance of the wall."""
    condim: int = 1
    """Contact dimensionality (1: frictionless)."""
    wall_solref: tuple[float, float] | None = None
    """``solref`` (time constant s, damping ratio) of the catheter-wall contacts; None: MuJoCo's default (0.02,
    1). MuJoCo raises a time constant below ``2 * timestep`` to ``2 * timestep`` (the stiffest stable contact).
    When set (or ``wall_solimp`` is), the wall geoms get contact priority 1 so the wall's parameters are used
    for its contacts instead of being averaged with the catheter geom's."""
    wall_solimp: tuple[float, float, float, float, float] | None = None
    """``solimp`` (dmin, dmax, width m, midpoint, power) of the catheter-wall contacts; None: MuJoCo's default
    (0.9, 0.95, 0.001, 0.5, 2)."""
    eulerdamp: bool = True
    """With ``integrator="euler"``: integrate joint damping implicitly (MuJoCo's default, which factorises
    ``M + h D`` a second time per step); False sets ``mjDSBL_EULERDAMP`` (explicit damping, one factorisation)."""
    naconmax_per_env: int = 400
    """Contact capacity per env for ``impl="warp"`` (MJX sums it over all envs)."""
    njmax: int = 2000
    """Constraint rows per env for ``impl="warp"``. 600 overflowed while DDPG trained on arch1 (the wire
    pressed into the wall makes hundreds of contacts with the 4 mm margin); 2000 did not."""
    mass_matrix: MassMatrix = "auto"
    """How MuJoCo Warp (``impl="warp"``) factorises the mass matrix M, and with it ``M - dt D`` (implicitfast)
    and ``M + dt D`` (Euler with implicit damping): ``auto``, MuJoCo Warp's own choice per kinematic tree
    (scalar Cholesky up to 6 DOFs, a dense tile Cholesky in shared memory up to 64, a level-by-level sparse L'DL
    in global memory beyond, so the 168-DOF CathSim wire is sparse); ``sparse``, the sparse L'DL for every tree;
    ``dense_tile``, one dense tile Cholesky per tree whatever its size (168 DOFs need 222 KiB of shared memory
    per thread block, which an H100/H200 has). Applied where the MJX model and data are made
    (``mjxcath.sim.mass_matrix.put_model_warp`` / ``make_data_warp``; its docstring has the details)."""
    tile_block_dim: int | None = None
    """Threads per block of MuJoCo Warp's tile Cholesky kernels (``BlockDim.cholesky_factorize`` and
    ``cholesky_factorize_solve``; ``impl="warp"`` only); None: MuJoCo Warp's default (32). A 168-DOF tile fills
    an SM's shared memory, so only one block runs per SM: more threads per block is its only parallelism."""

    def __post_init__(self) -> None:
        if self.timestep <= 0 or self.substeps < 1:
            raise ValueError(
                f"PhysicsConfig needs timestep > 0 and substeps >= 1, got {self.timestep}, {self.substeps}"
            )
        if self.mass_matrix not in MASS_MATRIX_OPTIONS:
            raise ValueError(f"mass_matrix must be one of {MASS_MATRIX_OPTIONS}, got {self.mass_matrix!r}")
        if self.tile_block_dim is not None and self.tile_block_dim < 1:
            raise ValueError(f"tile_block_dim must be None or >= 1, got {self.tile_block_dim}")

    @property
    def control_dt(self) -> float:
        """Seconds per control step."""
        return self.timestep * self.substeps

    @property
    def fluid(self) -> bool:
        """Whether fluid forces are active."""
        return self.fluid_density > 0 or self.fluid_viscosity > 0


PHYSICS_PRESETS: dict[str, PhysicsConfig] = {
    # CathSim 2024 (REFERENCE.md section 3)
    "cathsim": PhysicsConfig(),
    # same, without the fluid model: the options that MJX impl="jax" can also run
    "cathsim_nofluid": PhysicsConfig(fluid_density=0.0, fluid_viscosity=0.0),
}


def get_physics(physics: str | PhysicsConfig) -> PhysicsConfig:
    """A physics preset by name, or the config itself."""
    if isinstance(physics, PhysicsConfig):
        return physics
    if physics not in PHYSICS_PRESETS:
        raise ValueError(f"unknown physics preset {physics!r}; presets: {sorted(PHYSICS_PRESETS)}")
    return PHYSICS_PRESETS[physics]


class UnsupportedOptionError(ValueError):
    """A scene option that the chosen MJX implementation cannot simulate."""


def check_backend(physics: PhysicsConfig, impl: str, *, has_mesh_walls: bool, requires_impl=None) -> None:
    """Raise ``UnsupportedOptionError`` naming the option and the backend that can run it."""
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    if requires_impl is not None and impl not in requires_impl:
        raise UnsupportedOptionError(
            f"this phantom needs impl={requires_impl[0]!r} (its walls are mesh hulls); impl={impl!r} cannot run it"
        )
    if impl == "jax":
        if physics.mass_matrix != "auto" or physics.tile_block_dim is not None:
            raise UnsupportedOptionError(
                f"mass_matrix={physics.mass_matrix!r} / tile_block_dim={physics.tile_block_dim} choose MuJoCo "
                "Warp's factorisation of the mass matrix; impl='jax' has its own: use impl='warp', or "
                "mass_matrix='auto' and tile_block_dim=None"
            )
        if physics.fluid:
            raise UnsupportedOptionError(
                f"fluid forces (fluid_density={physics.fluid_density}, fluid_viscosity={physics.fluid_viscosity}) "
                "with the ellipsoid fluid model are not implemented in MJX impl='jax' (it has only the inertia-box "
                f"model, and not with integrator={physics.integrator!r}); use impl='warp', or the "
                "'cathsim_nofluid' preset"
            )
        if has_mesh_walls and physics.wall_margin > 0:
            raise UnsupportedOptionError(
                f"wall_margin={physics.wall_margin} on mesh walls (mesh-capsule margin) is not implemented in MJX "
                "impl='jax'; use impl='warp'"
            )
        if physics.solver not in ("newton", "cg"):
            raise UnsupportedOptionError(f"solver={physics.solver!r} is not available in impl='jax'")
