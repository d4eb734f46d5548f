"""Closed-loop search for push/rotate actions that bring the catheter head to the BCA target (MuJoCo C).

Random-shooting model-predictive control on the full 84-link wire: every ``k`` control steps the current
MuJoCo state is saved, ``n`` random plans of ``h`` macro-actions (slider command, rotator angle offset held
for ``k`` control steps; the rotator is servoed to the angle with a P-D law on the rotator joint) are
simulated from it, and the first macro-action of the cheapest plan is executed (the rest of that plan seeds
the next decision). Cost of a head position: remaining arc length along the insertion -> target centerline
from the head's nearest centerline point plus ``lateral_weight`` times the distance to that point, so a head
inside the LSA or LCCA is expensive; the plan cost is its best macro-step cost plus 0.3 x its final cost. The
search reads the simulator state (it is a planner, not a policy); what is recorded is the open-loop
per-control-step action sequence ``[push, rotate]`` in [-1, 1] that ``data.ctrl`` received, which is then
replayed from reset.

Usage: ``python scripts/scripted_bca.py --phantom arch1 --seed 1`` (arch2: ``--phantom arch2 --seed 1
--push-high 1.0 --decisions 60 --finish-decisions 4``) writes ``mjxcath/sim/phantoms/data/reach_<phantom>_<target>.json`` (actions,
distances, settings, replays with the ``--replay-sims`` presets) and ``docs/img/reach_<phantom>.png`` (top
view with the head path); a plan is penalised once the head leaves the lumen (``--outside-penalty``);
``--finish-decisions N`` goes on searching in the ``--finish-sim`` preset after the search reached the target;
``--replay-env FILE`` replays a recorded file in the jitted ``mjxcath.make("navigate", ...)`` env.
"""

from __future__ import annotations

import dataclasses
import json
import time

import mujoco
import numpy as np
import tyro

import mjxcath.sim.phantoms.arch  # noqa: F401  (registers the arches)
from mjxcath.extras import pyplot
from mjxcath.sim.fidelity import depth_outside_lumen, lumen_segments
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.presets import get_sim_preset
from mjxcath.sim.scene import Scene, build_scene

plt = pyplot("scripts/scripted_bca.py")


@dataclasses.dataclass(frozen=True)
class Args:
    """Command line."""

    phantom: str = "arch1"
    """Registered phantom."""
    target: str = "bca"
    """Target site."""
    seed: int = 0
    """Search seed."""
    k: int = 6
    """Control steps per macro-action."""
    n: int = 12
    """Random plans per decision."""
    h: int = 4
    """Macro-actions per plan."""
    decisions: int = 120
    """Maximal number of executed macro-actions."""
    push_low: float = -0.4
    """Lowest slider command of a random macro-action."""
    push_high: float = 0.6
    """Highest slider command of a random macro-action (the velocity actuator pushes with at most 5 x this, N,
    when the wire stalls)."""
    lateral_weight: float = 2.0
    """Weight of the head's distance from the centerline in the cost."""
    outside_penalty: float = 0.1
    """Cost (m) added to a plan's macro-steps from the first control step on which the head is outside every
    lumen tube (reaching the target through the wall does not count; 0: no check)."""
    success: float = 0.008
    """Success radius (m): the search stops once the head is this close to the target."""
    extra_decisions: int = 0
    """Macro-actions still planned and executed after the success radius is reached (the replays with other
    presets, e.g. with fluid drag, lag behind the search's own model)."""
    sim: str = "nofluid"
    """Simulation preset of the search (``mjxcath.sim.presets.SIM_PRESETS``)."""
    replay_sims: tuple[str, ...] = ("exact",)
    """Also replay the recorded actions open-loop in MuJoCo C with these presets."""
    decimals: int = 4
    """Actions are rounded to this many decimals before they are applied, so that the recorded sequence is
    exactly the executed one (the trajectory through the jams is sensitive to 1e-6 changes of the actions)."""
    finish_sim: str = "exact"
    """After the search has reached the target, replay its actions with this preset and, if that replay falls
    short, go on searching in this preset's model for at most ``finish_decisions`` macro-actions."""
    finish_decisions: int = 0
    """Macro-actions of that finishing search (0: none; with fluid, ~60 s each on one core)."""
    json_out: str = "mjxcath/sim/phantoms/data/reach_{phantom}_{target}.json"
    """Where the actions and results go."""
    png_out: str = "docs/img/reach_{phantom}.png"
    """Where the picture goes."""
    replay_env: str = ""
    """If set: only replay the actions of this JSON file in ``mjxcath.make("navigate", ...)`` (``impl``,
    ``physics`` as recorded in the file unless ``--env-impl`` is given) and print the distances."""
    env_impl: str = "warp"
    """MJX implementation for ``--replay-env``."""


@dataclasses.dataclass(frozen=True)
class Sim:
    """A scene with MuJoCo C data and the pieces of the cost.

    Attributes:
      scene: the assembled scene.
      data: MuJoCo data.
      target: (3,) target position.
      path: (P, 3) insertion -> target centerline resampled at 0.5 mm.
      arclen: (P,) arc length of ``path`` from the insertion point.
      rotator_dof: dof address of the rotator joint.
      lumen_segments: (S, 2, 3) segments of every lumen centerline of the phantom.
      lumen_radii: (S,) lumen radius per segment.
    """

    scene: Scene
    data: mujoco.MjData
    target: np.ndarray
    path: np.ndarray
    arclen: np.ndarray
    rotator_dof: int
    lumen_segments: np.ndarray
    lumen_radii: np.ndarray


def make_sim(phantom: str, target: str, sim: str) -> Sim:
    """Build ``phantom`` with the catheter and physics of the sim preset ``sim`` and the target centerline."""
    cath, phys = get_sim_preset(sim)
    sc = build_scene(cath, get_phantom(phantom), phys)
    m = sc.model
    cl = sc.phantom.centerlines[target][:, :3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cl, axis=0), axis=1))])
    ss = np.arange(0.0, s[-1], 0.0005)
    path = np.stack([np.interp(ss, s, cl[:, j]) for j in range(3)], axis=1)
    rv = int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "rotator")])
    tgt = m.site_pos[sc.target_sites[target]].copy()
    segs, rads, _ = lumen_segments(sc.phantom)
    return Sim(sc, mujoco.MjData(m), tgt, path, ss, rv, segs, rads)


def outside_lumen(sim: Sim, point: np.ndarray) -> bool:
    """Whether ``point`` (3,) is outside every lumen tube (the env's ``head_outside_lumen`` test)."""
    depth, _ = depth_outside_lumen(np.asarray(point, float)[None], sim.lumen_segments, sim.lumen_radii)
    return bool(depth[0] > 0)


def head(sim: Sim) -> np.ndarray:
    """(3,) current head position."""
    return sim.data.site_xpos[sim.scene.head_site].copy()


def cost(sim: Sim, lateral_weight: float) -> float:
    """Remaining centerline length from the head's nearest centerline point + weighted distance to it (m)."""
    dd = np.linalg.norm(sim.path - head(sim), axis=1)
    i = int(np.argmin(dd))
    return float(sim.arclen[-1] - sim.arclen[i] + lateral_weight * dd[i])


def control_step(sim: Sim, action: np.ndarray) -> None:
    """Apply ``action`` (2,) = [push, rotate] for one control step (``substeps`` physics steps)."""
    sim.data.ctrl[:] = action
    for _ in range(sim.scene.physics.substeps):
        mujoco.mj_step(sim.scene.model, sim.data)


def servo(sim: Sim, push: float, angle: float, decimals: int = 4) -> np.ndarray:
    """(2,) action: ``push`` on the slider, P-D rotator command towards the rotator angle ``angle``, rounded
    to ``decimals``."""
    d = sim.data
    rot = 2.0 * (angle - d.qpos[sim.scene.rotator_qpos]) - 0.1 * d.qvel[sim.rotator_dof]
    return np.round(np.array([push, np.clip(rot, -1.0, 1.0)]), decimals)


def search(
    sim: Sim, args: Args, prefix: np.ndarray | None = None, decisions: int | None = None
) -> tuple[np.ndarray, float]:
    """Random-shooting MPC from reset, after replaying the actions ``prefix`` (T0, 2) if given, for at most
    ``decisions`` (default ``args.decisions``) macro-actions. Returns all executed actions (T, 2), prefix
    included, and the best distance (m) reached with the head never outside the lumen."""
    m, d = sim.scene.model, sim.data
    mujoco.mj_resetData(m, d)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    saved = np.zeros(mujoco.mj_stateSize(m, spec))
    rng = np.random.default_rng(args.seed)
    actions: list[np.ndarray] = []
    best, prev, n_out, extra_left = np.inf, None, 0, args.extra_decisions
    for a in [] if prefix is None else prefix:
        control_step(sim, a)
        actions.append(a)
        n_out += int(outside_lumen(sim, head(sim)))
        if not n_out:
            best = min(best, float(np.linalg.norm(head(sim) - sim.target)))
    if best <= args.success:
        return np.array(actions), best
    t0 = time.time()
    for dec in range(args.decisions if decisions is None else decisions):
        mujoco.mj_getState(m, d, saved, spec)
        q0 = float(d.qpos[sim.scene.rotator_qpos])
        plans = [
            np.stack(
                [rng.uniform(args.push_low, args.push_high, args.h), rng.uniform(-np.pi, np.pi, args.h)],
                axis=1,
            )
            for _ in range(args.n)
        ]
        if prev is not None:  # warm start: the rest of the last plan, then hold still
            plans[0] = np.concatenate([prev[1:], prev[-1:] * [1.0, 0.0]])
        scores = []
        for plan in plans:
            mujoco.mj_setState(m, d, saved, spec)
            costs = []
            went_out = False  # once outside, every later macro-step of the plan carries the penalty
            for push, offset in plan:
                for _ in range(args.k):
                    control_step(sim, servo(sim, push, q0 + offset, args.decimals))
                    went_out = went_out or (args.outside_penalty > 0 and outside_lumen(sim, head(sim)))
                costs.append(cost(sim, args.lateral_weight) + args.outside_penalty * went_out)
            scores.append(min(costs) + 0.3 * costs[-1])
        prev = plans[int(np.argmin(scores))]
        mujoco.mj_setState(m, d, saved, spec)
        for _ in range(args.k):
            a = servo(sim, prev[0, 0], q0 + prev[0, 1], args.decimals)
            control_step(sim, a)
            actions.append(a)
            n_out += int(outside_lumen(sim, head(sim)))
            if not n_out:  # a target reached after the head left the lumen does not count
                best = min(best, float(np.linalg.norm(head(sim) - sim.target)))
        if dec % 5 == 0:
            msg = {"decision": dec, "dist_mm": round(float(np.linalg.norm(head(sim) - sim.target)) * 1e3, 1)}
            msg |= {"best_mm": round(best * 1e3, 1), "outside_steps": n_out, "s": round(time.time() - t0, 1)}
            print(json.dumps(msg))
        if best <= args.success:
            if extra_left == 0:
                break
            extra_left -= 1
    return np.array(actions), best


def replay(sim: Sim, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Replay ``actions`` (T, 2) open-loop from reset.

    Returns head path (T, 3), distances to the target (T,), final link centres (L, 3) and the per-step
    head-outside-lumen flags (T,) bool.
    """
    mujoco.mj_resetData(sim.scene.model, sim.data)
    path = np.zeros((len(actions), 3))
    out = np.zeros(len(actions), bool)
    for t, a in enumerate(actions):
        control_step(sim, a)
        path[t] = head(sim)
        out[t] = outside_lumen(sim, path[t])
    links = sim.data.geom_xpos[sim.scene.catheter_geoms].copy()
    return path, np.linalg.norm(path - sim.target, axis=1), links, out


def replay_env(path: str, impl: str) -> dict[str, float | int | str | None]:
    """Replay a recorded JSON's actions open-loop in the jitted navigation env (reset key 0, no insertion noise).

    Returns the closest and last head-target distances (mm), the first ``done`` step and the number of steps
    with ``metrics["head_outside_lumen"]``.
    """
    import jax
    import jax.numpy as jnp

    import mjxcath

    rec = json.load(open(path))
    env = mjxcath.make(
        "navigate",
        phantom=rec["phantom"],
        target=rec["target"],
        sim=rec["sim"],
        impl=impl,
        insertion_noise=0.0,
    )
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    dists, done_at, outside = [], None, 0
    for t, a in enumerate(rec["actions"]):
        state = step(state, jnp.asarray(a, jnp.float32))
        dists.append(float(state.metrics["distance"]))
        outside += int(state.metrics["head_outside_lumen"] > 0)
        if done_at is None and bool(state.done):
            done_at = t + 1
            break
    return {
        "sim": rec["sim"],
        "impl": impl,
        "best_distance_mm": round(min(dists) * 1e3, 2),
        "distance_at_last_step_mm": round(dists[-1] * 1e3, 2),
        "first_done_step": done_at,
        "head_outside_lumen_steps": outside,
    }


def replay_summary(sim: Sim, actions: np.ndarray, success: float) -> dict[str, float | int | None]:
    """Open-loop replay of ``actions`` in ``sim``: closest/last distance (mm), first success step, outside steps."""
    _, dist, _, out = replay(sim, actions)
    hit = np.flatnonzero(dist <= success)
    return {
        "best_distance_mm": round(float(dist.min()) * 1e3, 2),
        "final_distance_mm": round(float(dist[-1]) * 1e3, 2),
        "first_success_step": int(hit[0]) + 1 if len(hit) else None,
        "head_outside_lumen_steps": int(out[: hit[0] + 1 if len(hit) else len(out)].sum()),
    }


def main(args: Args) -> None:
    """Search, replay, save the actions and the picture (or only replay a JSON in the env)."""
    if args.replay_env:
        print(json.dumps(replay_env(args.replay_env, args.env_impl)))
        return
    sim = make_sim(args.phantom, args.target, args.sim)
    t0 = time.time()
    actions, best = search(sim, args)
    if args.finish_sim and args.finish_decisions:  # continue the search in the finish preset's own model
        actions, _ = search(
            make_sim(args.phantom, args.target, args.finish_sim), args, actions, args.finish_decisions
        )
    wall = time.time() - t0
    path, dist, links, _ = replay(sim, actions)
    control_dt = sim.scene.physics.control_dt
    result = {
        "phantom": args.phantom,
        "target": args.target,
        "sim": args.sim,
        "reset": "mj_resetData (straight wire, slider 0, no insertion noise); env: insertion_noise=0, key 0",
        "seed": args.seed,
        "search": {
            "extra_decisions": args.extra_decisions,
            "finish": [args.finish_sim, args.finish_decisions],
            "k": args.k,
            "n": args.n,
            "h": args.h,
            "push": [args.push_low, args.push_high],
            "lateral_weight": args.lateral_weight,
        },
        "search_wall_s": round(wall, 1),
        "control_dt": control_dt,
        "steps": len(actions),
        args.sim: replay_summary(sim, actions, args.success),
        "simulated_s": round(len(actions) * control_dt, 3),
    }
    for name in args.replay_sims:
        result[name] = replay_summary(make_sim(args.phantom, args.target, name), actions, args.success)
    result["actions"] = actions.tolist()
    print(json.dumps({k: v for k, v in result.items() if k != "actions"}))
    fmt = {"phantom": args.phantom, "target": args.target}
    with open(args.json_out.format(**fmt), "w") as f:
        json.dump(result, f)
    fig, ax = plt.subplots(figsize=(6, 6))
    v = sim.scene.phantom.visual_vertices * 1e3
    ax.plot(v[:, 0], v[:, 1], ",", color="0.75")
    ax.plot(path[:, 0] * 1e3, path[:, 1] * 1e3, "-", color="orange", lw=1, label="head path")
    ax.plot(links[:, 0] * 1e3, links[:, 1] * 1e3, "-", color="b", lw=2, label="catheter (last step)")
    ax.plot(sim.target[0] * 1e3, sim.target[1] * 1e3, "go", ms=8, label=f"{args.target} target")
    ax.add_patch(plt.Circle(sim.target[:2] * 1e3, args.success * 1e3, color="g", fill=False))
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(
        f"{args.phantom} ({args.sim}): closest head-target {dist.min() * 1e3:.1f} mm, "
        f"{len(actions)} steps ({len(actions) * control_dt:.2f} s)"
    )
    ax.legend(loc="lower left", fontsize=8)
    fig.savefig(args.png_out.format(**fmt), dpi=80)


if __name__ == "__main__":
    main(tyro.cli(Args))
