"""A pool of vessel phantoms that share one model layout, for envs that draw a phantom per episode.

Every phantom of a pool becomes its own compiled ``Scene`` (same catheter, same physics, one top camera framing
the whole pool), with its wall geoms padded to the pool's largest count by capsules far below the scene, so all
scenes have the same bodies, joints and geoms and differ only in the wall geoms' poses and sizes. A physics
backend then steps any env in any phantom: MJX swaps the wall rows of ``geom_pos`` / ``geom_quat`` /
``geom_size`` / ``geom_rbound`` / ``geom_aabb`` into its model per env (batched model fields under ``vmap``),
MuJoCo C steps each env with that phantom's own ``MjModel``.

``sample_arches(n, seed, types)`` draws procedural arches (``sample_arch_params``); ``build_pool`` compiles
them. ``POOL_VIEW`` is the box the pool's camera frames: it holds every arch the sampler draws (Types I-III,
tested), so pools drawn with different seeds (training and held-out arches) are seen at the same scale.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjxcath.sim.catheter import CatheterConfig
from mjxcath.sim.phantoms.arch import ArchParams, make_arch, sample_arch_params
from mjxcath.sim.phantoms.base import Phantom, WallGeoms
from mjxcath.sim.physics import PhysicsConfig
from mjxcath.sim.scene import Scene, build_scene, view_camera_pos

POOL_VIEW = (np.array([-0.17, -0.025, -0.045]), np.array([0.06, 0.165, 0.045]))
"""(lower, upper) corners (m) of the box a pool's top camera frames: every sampled arch lies inside it."""
PAD_DEPTH = -5.0
"""z (m) of the padding capsules: far below every phantom, where no catheter reaches."""
GEOM_FIELDS = ("geom_pos", "geom_quat", "geom_size", "geom_rbound", "geom_aabb")
"""The model fields in which the scenes of a pool differ."""


def sample_pool_params(n: int, seed: int = 0, types: tuple[int, ...] = (1, 2)) -> list[ArchParams]:
    """The parameters of ``sample_arches(n, seed, types)``'s arches (``arch_type`` of each gives its type)."""
    if n < 1:
        raise ValueError(f"sample_arches needs n >= 1 arches, got {n}")
    rng = np.random.default_rng(seed)
    return [sample_arch_params(rng, tuple(types)) for _ in range(n)]


def sample_arches(n: int, seed: int = 0, types: tuple[int, ...] = (1, 2)) -> list[Phantom]:
    """``n`` procedural arches drawn by ``sample_arch_params`` from ``numpy.random.default_rng(seed)``, named
    ``pool{seed}_{i}``."""
    params = sample_pool_params(n, seed, types)
    return [make_arch(x, name=f"pool{seed}_{i}") for i, x in enumerate(params)]


def unpadded_walls(scene: Scene) -> np.ndarray:
    """The wall geom ids of a pool's ``scene`` without its padding capsules (those at ``PAD_DEPTH``): what frames
    the phantom in a picture."""
    walls = np.asarray(scene.wall_geoms, int)
    return walls[scene.model.geom_pos[walls, 2] > PAD_DEPTH / 2]


def padded_walls(phantom: Phantom, count: int) -> Phantom:
    """``phantom`` with its wall capsules padded to ``count`` by tiny capsules at ``PAD_DEPTH`` (never touched)."""
    if len(phantom.walls) != 1 or phantom.walls[0].type != "capsule":
        kinds = [b.type for b in phantom.walls]
        raise ValueError(
            f"a phantom pool needs phantoms whose walls are one block of capsules (the procedural arches); "
            f"{phantom.name!r} has blocks {kinds}"
        )
    block = phantom.walls[0]
    extra = count - len(block)
    if extra < 0:
        raise ValueError(f"{phantom.name!r} has {len(block)} wall geoms, more than the pool's {count}")
    pos = np.zeros((extra, 3))
    pos[:, 0] = 0.01 * np.arange(extra)  # apart from each other: no degenerate bounding boxes
    pos[:, 2] = PAD_DEPTH
    size = np.tile([1e-4, 1e-4, 0.0], (extra, 1))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (extra, 1))
    walls = WallGeoms(
        type="capsule",
        size=np.concatenate([block.size, size]),
        pos=np.concatenate([block.pos, pos]),
        quat=np.concatenate([block.quat, quat]),
    )
    return dataclasses.replace(phantom, walls=(walls,))


@dataclasses.dataclass(frozen=True)
class PhantomPool:
    """Compiled scenes of several phantoms with one layout (see the module docstring)."""

    scenes: tuple[Scene, ...]
    """One scene per phantom; ``scenes[0]`` gives the layout (indices, camera) every scene shares."""
    fields: dict[str, np.ndarray]
    """``GEOM_FIELDS`` name -> (K, ngeom, ...) the field of every scene's model (float32)."""

    @property
    def scene(self) -> Scene:
        """The layout scene (the first phantom's)."""
        return self.scenes[0]

    @property
    def names(self) -> tuple[str, ...]:
        """The phantoms' names, in pool order."""
        return tuple(s.phantom.name for s in self.scenes)

    def __len__(self) -> int:
        return len(self.scenes)


def build_pool(
    catheter: CatheterConfig,
    phantoms: list[Phantom],
    physics: PhysicsConfig,
    view: tuple[np.ndarray, np.ndarray] = POOL_VIEW,
) -> PhantomPool:
    """Compile ``phantoms`` into a ``PhantomPool``: walls padded to the largest count, one camera over ``view``.

    Raises ValueError if the phantoms do not share the insertion point and direction and the target names (the
    wire's reset and the env's targets are the same in every scene), or if their walls are not capsules.
    """
    if not phantoms:
        raise ValueError("build_pool needs at least one phantom")
    first = phantoms[0]
    for p in phantoms[1:]:
        same = np.allclose(p.insertion_pos, first.insertion_pos, atol=1e-9) and np.allclose(
            p.insertion_dir, first.insertion_dir, atol=1e-9
        )
        if not same or set(p.targets) != set(first.targets):
            raise ValueError(
                f"the phantoms of a pool must share the insertion point, its direction and the target names: "
                f"{p.name!r} (insertion {p.insertion_pos}, targets {sorted(p.targets)}) differs from "
                f"{first.name!r} (insertion {first.insertion_pos}, targets {sorted(first.targets)})"
            )
    count = max(p.num_wall_geoms for p in phantoms)
    cam = view_camera_pos(view[0], view[1], first.camera_fovy)
    scenes = tuple(
        build_scene(catheter, dataclasses.replace(padded_walls(p, count), camera_pos=cam), physics)
        for p in phantoms
    )
    m0 = scenes[0].model
    for s in scenes[1:]:
        m = s.model
        if (m.nq, m.nv, m.nu, m.ngeom, m.nbody) != (m0.nq, m0.nv, m0.nu, m0.ngeom, m0.nbody):
            raise ValueError(f"the scene of {s.phantom.name!r} does not have the pool's layout")
    fields = {f: np.stack([getattr(s.model, f) for s in scenes]).astype(np.float32) for f in GEOM_FIELDS}
    return PhantomPool(scenes=scenes, fields=fields)
