"""The built-in test phantom ``tube``: a bent tube with one side branch, walls of capsule staves.

Small (a few hundred wall geoms) so that CPU tests with ``impl="jax"`` compile quickly. Layout, in the top-view
(x, y) plane at z = 0: the catheter enters at the origin going +y; after a straight run the main tube bends left
(towards -x) by 90 degrees; a side branch leaves the straight run towards +x. Targets ``main`` (end of the main
tube) and ``branch`` (inside the side branch), each a fixed depth before the segment's end.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mjxcath.sim.phantoms.base import Phantom
from mjxcath.sim.phantoms.geometry import arc, vessel_tree_walls


@dataclasses.dataclass(frozen=True)
class TubeParams:
    """Parameters of the test tube (metres, radians)."""

    radius: float = 0.008
    """Lumen radius of the main tube."""
    straight: float = 0.045
    """Length of the straight entry run along +y."""
    bend_radius: float = 0.03
    """Centerline radius of the 90-degree left bend."""
    exit_length: float = 0.03
    """Length of the straight run after the bend (along -x)."""
    branch_radius: float = 0.0065
    """Lumen radius of the side branch."""
    branch_at: float = 0.03
    """Distance along the entry run where the branch centerline starts."""
    branch_angle: float = np.deg2rad(50.0)
    """Angle between the branch and the entry run (towards +x)."""
    branch_length: float = 0.04
    """Branch centerline length."""
    target_depth: float = 0.012
    """How far before a segment's end its target sits."""
    n_around: int = 16
    """Staves per ring."""
    stave_radius: float = 0.0015
    """Capsule radius of the wall staves."""
    spacing: float = 0.006
    """Centerline step between rings."""


def make_tube(params: TubeParams = TubeParams()) -> Phantom:
    """Build the test phantom from its parameters (deterministic)."""
    p = params
    start = np.array([0.0, -0.01, 0.0])  # the tube starts 1 cm behind the insertion point
    entry = np.stack([np.zeros(10), np.linspace(start[1], p.straight, 10), np.zeros(10)], axis=1)
    bend = arc(
        center=np.array([-p.bend_radius, p.straight, 0.0]),
        start=entry[-1],
        axis=np.array([0.0, 0.0, 1.0]),
        angle=np.pi / 2,
        n=24,
    )
    d_exit = np.array([-1.0, 0.0, 0.0])
    exit_ = bend[-1] + np.linspace(0.0, p.exit_length, 8)[1:, None] * d_exit
    main = np.concatenate([entry, bend[1:], exit_])
    b0 = np.array([0.0, p.branch_at, 0.0])
    b_dir = np.array([np.sin(p.branch_angle), np.cos(p.branch_angle), 0.0])
    branch = b0 + np.linspace(0.0, p.branch_length, 12)[:, None] * b_dir
    segments = {
        "main": (main, np.full(len(main), p.radius)),
        "branch": (branch, np.full(len(branch), p.branch_radius)),
    }
    walls, (verts, faces), resampled = vessel_tree_walls(
        segments, n_around=p.n_around, stave_radius=p.stave_radius, spacing=p.spacing
    )
    targets = {
        "main": main[-1] - p.target_depth * d_exit,
        "branch": branch[-1] - p.target_depth * b_dir,
    }
    # the branch's centerline as seen from the insertion point: entry run up to the ostium, then the branch
    to_branch = np.concatenate([entry[entry[:, 1] < p.branch_at], branch])
    centerlines = {
        "main": np.concatenate([main, np.full((len(main), 1), p.radius)], axis=1),
        "branch": np.concatenate(
            [to_branch, np.where(to_branch[:, 1:2] < p.branch_at, p.radius, p.branch_radius)], axis=1
        ),
    }
    del resampled
    return Phantom(
        name="tube",
        walls=(walls,),
        visual_vertices=verts,
        visual_faces=faces,
        insertion_pos=np.zeros(3),
        insertion_dir=np.array([0.0, 1.0, 0.0]),
        targets=targets,
        centerlines=centerlines,
        lumen={k: np.concatenate([pts, r[:, None]], axis=1) for k, (pts, r) in segments.items()},
    )
