"""Search scripted push/rotate programs that bring the catheter head to the BCA target (MuJoCo C, CPU).

A program is a list of phases ``(rotator angle, push command, control steps)``; the rotator is servoed to the
phase's angle (P-D on the rotator joint), the slider gets the push command. The search draws random 5-phase
programs (orient the J tip and let it relax, push, pull back, re-orient, push) and keeps the one whose head
comes closest to the target. MuJoCo C runs the same model as MJX (``impl="warp"`` matches it within 0.2 mm,
see REFERENCE.md section 6); the ``cathsim_nofluid`` preset is used for speed.

Usage: ``python scripts/scripted_bca.py --phantom arch1 --tries 60``; writes the best program as JSON and a
picture of the final catheter to ``docs/img/scripted_<phantom>.png``.
"""

from __future__ import annotations

import dataclasses
import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

import mjxcath.phantoms.arch  # noqa: E402,F401  (registers the arches)
from mjxcath.catheter import cathsim  # noqa: E402
from mjxcath.phantoms import get_phantom  # noqa: E402
from mjxcath.physics import get_physics  # noqa: E402
from mjxcath.scene import build_scene  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Args:
    """Command line."""

    phantom: str = "arch1"
    """Registered phantom."""
    target: str = "bca"
    """Target site."""
    tries: int = 60
    """Random programs to evaluate."""
    seed: int = 0
    """Search seed."""
    success: float = 0.008
    """Success radius (m)."""
    physics: str = "cathsim_nofluid"
    """Physics preset."""
    out: str = "docs/img"
    """Folder for the picture."""


def main(args: Args) -> None:
    """Run the search and save the best program and its picture."""
    ph = get_phantom(args.phantom)
    phys = get_physics(args.physics)
    sc = build_scene(cathsim(), ph, phys)
    m, d = sc.model, mujoco.MjData(sc.model)
    tgt = m.site_pos[sc.target_sites[args.target]].copy()
    rq = sc.rotator_qpos
    rv = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "rotator")]

    def run(program: list[tuple[float, float, int]]) -> float:
        mujoco.mj_resetData(m, d)
        best = np.inf
        for theta, push, n in program:
            for _ in range(n):
                d.ctrl[:] = [push, np.clip(2.0 * (theta - d.qpos[rq]) - 0.1 * d.qvel[rv], -1, 1)]
                for _ in range(phys.substeps):
                    mujoco.mj_step(m, d)
                best = min(best, float(np.linalg.norm(d.site_xpos[sc.head_site] - tgt)))
                if best <= args.success:
                    return best
        return best

    rng = np.random.default_rng(args.seed)
    results = []
    for i in range(args.tries):
        th1, th2 = rng.uniform(0, 2 * np.pi, 2)
        n1, n2, p1 = int(rng.integers(20, 120)), int(rng.integers(0, 60)), float(rng.uniform(0.3, 1.0))
        prog = [(th1, 0.0, 100), (th1, p1, n1), (th1, -1.0, n2), (th2, 0.0, 30), (th2, 1.0, 150)]
        results.append((run(prog), prog))
        print(json.dumps({"try": i, "best_mm": round(results[-1][0] * 1e3, 1)}), flush=True)
    best, prog = min(results, key=lambda r: r[0])
    run(prog)
    print(json.dumps({"phantom": args.phantom, "best_mm": round(best * 1e3, 1), "program": prog}))
    links = d.geom_xpos[sc.catheter_geoms] * 1e3
    fig, ax = plt.subplots(figsize=(6, 6))
    v = ph.visual_vertices * 1e3
    ax.plot(v[:, 0], v[:, 1], ",", color="0.7")
    ax.plot(links[:, 0], links[:, 1], "-", color="b", lw=2, label="catheter")
    ax.plot(tgt[0] * 1e3, tgt[1] * 1e3, "go", ms=10, label=args.target)
    ax.set_aspect("equal")
    ax.set_title(f"{args.phantom}: best head-target distance {best * 1e3:.1f} mm")
    ax.legend()
    fig.savefig(f"{args.out}/scripted_{args.phantom}.png", dpi=80)


if __name__ == "__main__":
    main(tyro.cli(Args))
