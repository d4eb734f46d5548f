"""The phantom interface: what a vessel model hands to scene assembly.

A phantom is plain data (numpy arrays, metres, world frame): collision geoms for the vessel wall, an optional set
of collision meshes (for imported convex hulls), a visual lumen surface, where and in which direction the
catheter enters, and named targets. Procedural arches, the built-in test tube and imported CathSim folders all
produce this one type.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

GeomType = Literal["box", "capsule", "sphere", "cylinder", "ellipsoid", "mesh"]


@dataclasses.dataclass(frozen=True)
class WallGeoms:
    """A homogeneous block of wall geoms of one primitive type (vectorised: one row per geom).

    Attributes:
      type: MuJoCo geom type name.
      size: (N, 3) MuJoCo ``size`` per geom (box: half extents; capsule: radius, half-length, unused).
      pos: (N, 3) centres.
      quat: (N, 4) orientations, (w, x, y, z).
      mesh: for ``type == "mesh"``, the mesh asset name of each geom (N names); else empty.
    """

    type: GeomType
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    mesh: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.pos)
        for name, arr, width in (("size", self.size, 3), ("pos", self.pos, 3), ("quat", self.quat, 4)):
            if np.shape(arr) != (n, width):
                raise ValueError(f"WallGeoms.{name} must have shape ({n}, {width}), got {np.shape(arr)}")
        if self.type == "mesh" and len(self.mesh) != n:
            raise ValueError(
                f"WallGeoms of type 'mesh' need one mesh name per geom ({n}), got {len(self.mesh)}"
            )

    def __len__(self) -> int:
        return len(self.pos)


@dataclasses.dataclass(frozen=True)
class Phantom:
    """A vessel model in world coordinates (metres).

    Attributes:
      name: identifier, used in the model's body and geom names.
      walls: collision geometry of the vessel wall, as blocks of primitive (or mesh) geoms.
      meshes: collision mesh assets referenced by ``walls`` blocks of type ``mesh``: name -> (V, 3) vertices
        (convex hulls; faces are recomputed by MuJoCo).
      visual_vertices: (V, 3) vertices of the lumen surface, for rendering (not for collision).
      visual_faces: (F, 3) int triangle indices into ``visual_vertices``.
      insertion_pos: (3,) where the catheter tip sits at reset (slider at 0).
      insertion_dir: (3,) unit vector, direction of pushing at the insertion point.
      targets: target name -> (3,) position, e.g. ``{"bca": ..., "lcca": ...}``.
      centerlines: optional branch name -> (P, 4) rows of (x, y, z, lumen radius) from the insertion point to
        that branch's end; used by tests and samplers.
      lumen: optional segment name -> (P, 4) rows of (x, y, z, lumen radius) covering the WHOLE lumen (every
        vessel segment of the tree, e.g. the ascending aorta too); the env's outside-lumen check uses it, falling
        back to ``centerlines``.
      requires_impl: physics backends that can simulate these walls (None: all). Imported mesh hulls need
        ``("warp", "c")`` because ``impl="jax"`` lacks mesh-capsule margins and compiles one group per mesh.
      camera_pos: position of the top camera (looking down -z); None: above the centre of the visual mesh, high
        enough for the whole mesh to fit the field of view.
      camera_fovy: vertical field of view of the top camera (degrees).
    """

    name: str
    walls: tuple[WallGeoms, ...]
    visual_vertices: np.ndarray
    visual_faces: np.ndarray
    insertion_pos: np.ndarray
    insertion_dir: np.ndarray
    targets: dict[str, np.ndarray]
    meshes: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    centerlines: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    lumen: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    requires_impl: tuple[str, ...] | None = None
    camera_pos: np.ndarray | None = None
    camera_fovy: float = 45.0

    def __post_init__(self) -> None:
        d = np.asarray(self.insertion_dir, dtype=float)
        if d.shape != (3,) or not np.isclose(np.linalg.norm(d), 1.0, atol=1e-6):
            raise ValueError(f"Phantom.insertion_dir must be a unit 3-vector, got {self.insertion_dir!r}")
        if np.shape(self.insertion_pos) != (3,):
            raise ValueError(
                f"Phantom.insertion_pos must have shape (3,), got {np.shape(self.insertion_pos)}"
            )
        if not self.targets:
            raise ValueError("Phantom.targets must name at least one target")
        for block in self.walls:
            for mesh in block.mesh:
                if mesh not in self.meshes:
                    raise ValueError(f"wall geom references mesh {mesh!r}, which is not in Phantom.meshes")

    @property
    def num_wall_geoms(self) -> int:
        """Number of collision geoms in the vessel wall."""
        return sum(len(b) for b in self.walls)

    def target(self, name: str) -> np.ndarray:
        """Position of a named target; a clear error lists the available ones."""
        if name not in self.targets:
            raise KeyError(f"phantom {self.name!r} has no target {name!r}; available: {sorted(self.targets)}")
        return np.asarray(self.targets[name], dtype=float)
