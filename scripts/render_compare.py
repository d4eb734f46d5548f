"""Compare the JAX top-view renderer with MuJoCo's; save ours | MuJoCo's | difference as a PNG.

MuJoCo's side is its segmentation rendering (no multisampling, fine tessellation) mapped to the same grey
levels, vessel from the ``phantom_visual`` mesh alone and catheter drawn alone (in MuJoCo the opaque vessel
mesh would hide the wire). Prints catheter and vessel IoUs and the head-pixel error over random chain poses.

    MUJOCO_GL=osmesa python scripts/render_compare.py --out docs/img/render_compare.png
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    """Command-line options."""

    out: str = "docs/img/render_compare.png"
    """Output PNG path."""
    poses: int = 20
    """Random chain poses for the accuracy statistics."""
    seed: int = 0
    """Seed of the random joint angles."""
    upscale: int = 3
    """Nearest-neighbour upscaling of the PNG panels."""


def main(args: Args) -> None:
    """Render both ways, print the statistics, write the PNG."""
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    import jax
    import jax.numpy as jnp
    import mujoco

    from mjxcath.extras import require
    from mjxcath.render import TopViewRenderer
    from mjxcath.render.segmentation import mujoco_segmentation
    from mjxcath.sim.catheter import tiny
    from mjxcath.sim.phantoms.tube import make_tube
    from mjxcath.sim.physics import PhysicsConfig
    from mjxcath.sim.scene import build_scene

    cv2 = require("cv2", "scripts/render_compare.py")
    iio = require("imageio.v3", "scripts/render_compare.py")

    tube = make_tube()
    rng = np.random.default_rng(args.seed)
    rows = []
    for label, kw, size in (
        ("paper scale 128x128", {}, 128),
        ("close-up 256x256", {"camera_pos": np.array([0.0, 0.03, 0.12]), "camera_fovy": 40.0}, 256),
    ):
        # the project's own scene: a 30-link wire in the test tube, seen by the phantom's top camera
        sc = build_scene(tiny(num_links=28), dataclasses.replace(tube, **kw), PhysicsConfig())
        model = sc.model
        opts = dict(width=size, height=size, catheter_geoms=sc.catheter_geoms)
        r = TopViewRenderer(model, sc.phantom, antialias=False, background_supersample=1, **opts)
        r_aa = TopViewRenderer(model, sc.phantom, **opts)
        state_fn, coverage_fn = jax.jit(r.render_state), jax.jit(r.coverage)
        vis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "phantom_visual")
        head = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "head")
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        vessel = mujoco_segmentation(model, data, size, np.array([vis])) == vis
        v_iou = (vessel & r.vessel_mask).sum() / (vessel | r.vessel_mask).sum()
        ious, head_err = [], []
        for k in range(args.poses):
            data.qpos[:] = rng.normal(0.0, 0.15, model.nq)
            mujoco.mj_forward(model, data)
            seg = mujoco_segmentation(model, data, size, r.geom_ids)
            theirs = np.isin(seg, r.geom_ids)
            state = state_fn(jnp.asarray(data.geom_xpos), jnp.asarray(data.geom_xmat))
            ours = np.asarray(coverage_fn(state)) > 0.5
            ious.append((ours & theirs).sum() / (ours | theirs).sum())
            last = mujoco_segmentation(model, data, size, r.geom_ids, site=head) == head
            if last.sum() >= 4:
                (col, row), _ = r.project(jnp.asarray(data.site_xpos[head]))
                i, j = np.nonzero(last)
                head_err.append(float(np.hypot(col - (j.mean() + 0.5), row - (i.mean() + 0.5))))
            if k == 0:
                cfg = r.config
                mj_img = np.where(vessel, cfg.lumen_level, cfg.surround_level)
                mj_img = np.where(theirs, cfg.catheter_level, mj_img).astype(np.uint8)
                ours_img = np.asarray(r.draw(state))
                aa_img = np.asarray(r_aa.draw(state))
                diff = np.abs(ours_img.astype(int) - mj_img.astype(int)).astype(np.uint8)
                rows.append((label, [aa_img, ours_img, mj_img, diff]))
        msg = f"{label}: vessel IoU {v_iou:.4f}; catheter IoU over {args.poses} poses: "
        msg += f"mean {np.mean(ious):.4f}, min {np.min(ious):.4f}"
        if head_err:
            msg += f"; head vs MuJoCo's head site: max {np.max(head_err):.2f} px ({len(head_err)} poses)"
        print(msg)

    s = args.upscale
    panel_rows = []
    for _, panels in rows:
        big = [cv2.resize(p, (s * 128, s * 128), interpolation=cv2.INTER_NEAREST) for p in panels]
        sep = np.full((big[0].shape[0], 4), 255, np.uint8)
        panel_rows.append(np.concatenate(sum(([b, sep] for b in big), [])[:-1], axis=1))
    out = np.concatenate([panel_rows[0], np.full((4, panel_rows[0].shape[1]), 255, np.uint8), panel_rows[1]])
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    iio.imwrite(args.out, out)
    print(f"wrote {args.out}: columns = ours (antialiased) | ours (hard mask) | MuJoCo | |hard - MuJoCo|")


if __name__ == "__main__":
    main(tyro.cli(Args))
