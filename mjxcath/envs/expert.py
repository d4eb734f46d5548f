"""A closed-loop scripted expert for the navigation env: centerline following with rotation.

The expert reads the simulator (the head, the capsules of the wire's tip) and the phantom's centerlines; a learner
never sees these. Each control step it decides, in this order:

1. **Back out of a wrong branch.** If the head is more than ``enter`` (m) along another branch's centerline (the
   phantom's other centerlines and its lumen's, e.g. the descending aorta) past
   the point where that branch leaves the target's path, within ``wrong_branch_margin`` x its radius of it and
   nearer to it than to the target's path, pull (``pull``) for ``retract_steps`` steps while turning (``spin``).
2. **Turn while stuck.** If the head's arc length along the target's path has not grown by ``progress`` (m) for
   ``stall_steps`` steps, push and turn at ``spin``: the pre-curved tip sweeps round until it finds the way on.
3. **Otherwise aim the tip.** Push (``push``) and turn the tip's bend towards the target's centerline
   ``look_ahead`` (m) ahead of the head: the rotation command is ``align_gain`` x the signed angle, about the tip's
   axis, between the bend (head minus the capsule ``tip_link`` links back, perpendicular to that capsule's axis)
   and the direction to the look-ahead point (perpendicular to the same axis), clipped to [-1, 1].

``ScriptedExpert.act`` is pure and batched by ``jax.vmap`` like the env; the memory (best arc so far, steps
stalled, retraction steps left) restarts whenever the env's previous step ended an episode (``state.done``). On
an env with a phantom pool (``NavConfig.arch_pool``, ``arch_pool_extra``) it follows the centerlines of each
episode's arch (``state.info["arch"]``): every pool phantom's route is built once, and a step picks its arch's.
``mjxcath.algos.demos.record_expert`` runs it over a batch and keeps its episodes as demonstrations.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxcath.envs.base import State
from mjxcath.envs.geodesic import GeodesicPath
from mjxcath.envs.navigation import CatheterNavigation
from mjxcath.sim.phantoms import Phantom


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """The expert's gains and thresholds (lengths in metres, counts in control steps).

    The defaults solve arch1 and arch2 from random initial rotations (tests/test_expert.py,
    docs/RESULTS.md "Demonstrations and behaviour cloning")."""

    push: float = 1.0
    """Push command while advancing."""
    pull: float = -0.5
    """Push command while backing out of a wrong branch."""
    spin: float = 0.9
    """Rotation command while stuck or backing out."""
    align_gain: float = 1.0
    """Rotation command per radian of misalignment between the tip's bend and the way ahead."""
    look_ahead: float = 0.015
    """How far ahead of the head, along the target's centerline, the tip is aimed."""
    progress: float = 0.002
    """Arc-length gain that counts as progress."""
    stall_steps: int = 10
    """Steps without progress before turning on the spot."""
    retract_steps: int = 10
    """Steps of pulling once the head is found in a wrong branch."""
    enter: float = 0.012
    """How far along another branch, outside the target's tube, the head must be to count as in it."""
    wrong_branch_margin: float = 1.2
    """The head is in another branch if within this multiple of that branch's radius of its centerline."""
    tip_link: int = 6
    """The tip's bend is measured from the capsule this many links back from the head's."""

    def __post_init__(self) -> None:
        for name in ("look_ahead", "progress", "enter", "wrong_branch_margin"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ExpertConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("stall_steps", "retract_steps", "tip_link"):
            if not getattr(self, name) >= 1:
                raise ValueError(f"ExpertConfig.{name} must be an integer >= 1, got {getattr(self, name)}")
        for name in ("push", "pull", "spin"):
            if not -1.0 <= getattr(self, name) <= 1.0:
                raise ValueError(
                    f"ExpertConfig.{name} must be in [-1, 1] (an action), got {getattr(self, name)}"
                )


@struct.dataclass
class ExpertMemory:
    """What the expert carries from step to step (one env's; add a batch axis for a batch)."""

    best_arc: jax.Array
    """Largest arc length along the target's path reached (m)."""
    stalled: jax.Array
    """Steps since the arc length last grew by ``progress``."""
    retract: jax.Array
    """Steps of pulling left."""


Branch = tuple[GeodesicPath, jax.Array, jax.Array, jax.Array]
"""Another branch than the target's: its path, and at its vertices' arc lengths how far each lies from the nearest
vertex inside the target's tube (0 for those inside) and its radius."""


def other_branches(phantom: Phantom, target_name: str, path: GeodesicPath) -> list[Branch]:
    """Every centerline and lumen line of ``phantom`` but the target's that leaves the target's path ``path``."""
    out: list[Branch] = []
    others = list(phantom.centerlines.items()) + list((phantom.lumen or {}).items())
    for name, other in others:
        other = np.asarray(other, np.float64)
        if name == target_name or len(other) < 2:
            continue
        arcs = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(other[:, :3], axis=0), axis=1))])
        lateral = np.asarray(jax.vmap(path.project)(jnp.asarray(other[:, :3], jnp.float32))[1])
        inside = lateral <= other[:, 3]
        if inside.all():
            continue  # runs inside the target's path all along
        depth = (
            np.min(np.abs(arcs[:, None] - arcs[inside][None, :]), axis=1)
            if inside.any()
            else np.full(len(arcs), np.inf)
        )
        branch = GeodesicPath(other[:, :3], other[-1, :3])
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        out.append((branch, f32(arcs), f32(depth), f32(other[:, 3])))
    return out


class ScriptedExpert:
    """The expert of the module docstring for one env (its phantom or phantom pool, target and wire)."""

    def __init__(self, env: CatheterNavigation, config: ExpertConfig = ExpertConfig()) -> None:
        phantoms = [sc.phantom for sc in env.pool.scenes] if env.pool is not None else [env.scene.phantom]
        for phantom, path in zip(phantoms, env.target_paths, strict=True):
            if path is None:
                raise ValueError(
                    f"the scripted expert follows the centerline to the target {env.target_name!r}, and phantom "
                    f"{phantom.name!r} has none (it has centerlines for {sorted(phantom.centerlines)})"
                )
        n_links = len(env.scene.catheter_geoms)
        if config.tip_link >= n_links:
            raise ValueError(
                f"ExpertConfig.tip_link must be < the wire's {n_links} links, got {config.tip_link}"
            )
        self.env, self.config = env, config
        #: per phantom (one without a pool; a pool's in pool order): the target's path and the other branches
        self.routes: list[tuple[GeodesicPath, list[Branch]]] = [
            (path, other_branches(phantom, env.target_name, path))
            for phantom, path in zip(phantoms, env.target_paths, strict=True)
        ]

    def init(self) -> ExpertMemory:
        """One env's memory at the start of an episode."""
        return ExpertMemory(
            best_arc=jnp.full((), -jnp.inf, jnp.float32),
            stalled=jnp.zeros((), jnp.int32),
            retract=jnp.zeros((), jnp.int32),
        )

    def in_wrong_branch(self, head: jax.Array, arch: int | jax.Array | None = None) -> jax.Array:
        """bool: the head (3,) is inside another branch than the target's (module docstring, rule 1); ``arch``:
        the pool phantom's (None: the env's one phantom)."""
        return self._route_terms(head, arch)[2]

    def _route_terms(self, head: jax.Array, arch: int | jax.Array | None) -> tuple[jax.Array, ...]:
        """``(arc length along the target's path, the point look_ahead past it, in a wrong branch)`` of the head
        on phantom ``arch``'s route (a pool: ``lax.switch`` over the routes)."""
        fns = [functools.partial(self._terms_on, path, branches) for path, branches in self.routes]
        if arch is None or len(fns) == 1:
            return fns[0](head)
        return jax.lax.switch(jnp.asarray(arch, jnp.int32), fns, head)

    def _terms_on(self, path: GeodesicPath, branches: list[Branch], head: jax.Array) -> tuple[jax.Array, ...]:
        s, lateral_target = path.project(head)
        flags = [jnp.zeros((), bool)]
        for branch, arcs, depth, radius in branches:
            sb, lateral = branch.project(head)
            flags.append(
                (jnp.interp(sb, arcs, depth) > self.config.enter)
                & (lateral < jnp.interp(sb, arcs, radius) * self.config.wrong_branch_margin)
                & (lateral < lateral_target)
            )
        return s, path.point_at(s + self.config.look_ahead), jnp.any(jnp.stack(flags))

    def act(self, state: State, memory: ExpertMemory) -> tuple[jax.Array, ExpertMemory]:
        """``(action (2,), memory)`` for one env's ``state``."""
        c = self.config
        memory = jax.tree.map(lambda fresh, m: jnp.where(state.done > 0, fresh, m), self.init(), memory)
        ro = self.env.physics.readout(state.data)
        head = ro.head
        s, ahead_point, wrong = self._route_terms(head, state.info.get("arch"))
        axis = ro.cath_axis[-c.tip_link]
        bend = head - ro.cath_pos[-c.tip_link]
        bend = bend - jnp.dot(bend, axis) * axis
        ahead = ahead_point - head
        ahead = ahead - jnp.dot(ahead, axis) * axis
        angle = jnp.arctan2(jnp.dot(axis, jnp.cross(bend, ahead)), jnp.dot(bend, ahead))

        progress = s > memory.best_arc + c.progress
        best = jnp.where(progress, s, memory.best_arc)
        stalled = jnp.where(progress, 0, memory.stalled + 1)
        retract = jnp.where(
            wrong & (memory.retract == 0), c.retract_steps, jnp.maximum(memory.retract - 1, 0)
        )
        backing = retract > 0
        best = jnp.where(backing, s, best)
        stalled = jnp.where(backing, 0, stalled)
        turning = backing | (stalled > c.stall_steps)
        rotate = jnp.where(turning, c.spin, jnp.clip(c.align_gain * angle, -1.0, 1.0))
        push = jnp.where(backing, c.pull, c.push)
        action = jnp.stack([push, rotate]).astype(jnp.float32)
        return action, ExpertMemory(best_arc=best, stalled=stalled.astype(jnp.int32), retract=retract)
