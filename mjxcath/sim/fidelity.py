"""Fidelity of the fast simulation presets against ``exact``, in MuJoCo C.

The same scripted action sequences are run open-loop in each preset's scene (``mujoco.mj_step``, the action
held for the preset's ``substeps`` physics steps per 12 ms control step). After every control step the harness
records the head position and the wall force (the sum of the normal forces of all catheter-wall contacts, from
``mujoco.mj_contactForce``). A preset is compared with the reference (``exact``) by the head deviation per
step (mean and max over steps), the wall-force deviation and whether the success outcomes agree (for each
target: did the head come within ``success_radius`` of it, the navigation env's success test). The
single-thread physics throughput of each preset is measured on the same runs (time spent inside ``mj_step``
only).

``wall_check`` is the adversarial counterpart: full push with full rotation into the wall (``make_wall_sequences``),
the head tested against ``Phantom.lumen`` as the env's ``head_outside_lumen`` does, wall crossings told apart from
exits through an open vessel end; it reports crossings, depth, wall forces, solver iterations and C cost per preset.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Sequence

import mujoco
import numpy as np

from mjxcath.sim.catheter import CatheterConfig
from mjxcath.sim.phantoms import get_phantom
from mjxcath.sim.phantoms.base import Phantom
from mjxcath.sim.physics import PhysicsConfig
from mjxcath.sim.presets import get_sim_preset
from mjxcath.sim.scene import Scene, build_scene

ACCEPT_MEAN_HEAD_MM = 2.0
"""A fast preset is acceptable when its mean head deviation from the reference is below this (mm)."""


@dataclasses.dataclass(frozen=True)
class ActionSequence:
    """A scripted open-loop action sequence.

    Attributes:
      name: identifier used in the report.
      actions: (T, 2) float array of [push/pull, rotate] in [-1, 1], one row per control step.
    """

    name: str
    actions: np.ndarray


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """What one run of a sequence recorded, one row per control step.

    Attributes:
      head: (T, 3) head position after each control step (m).
      wall_force: (T,) sum of the normal forces of the catheter-wall contacts after each control step (N).
      physics_steps: number of ``mj_step`` calls.
      step_seconds: wall-clock seconds spent inside ``mj_step``.
      diverged: whether the state became non-finite (the run stops there; later rows repeat the last finite
      one).
    """

    head: np.ndarray
    wall_force: np.ndarray
    physics_steps: int
    step_seconds: float
    diverged: bool


def _smooth_random(rng: np.random.Generator, num_steps: int, push_mean: float, corr_steps: int) -> np.ndarray:
    """(T, 2) low-pass filtered noise: push around ``push_mean``, rotation around 0, clipped to [-1, 1]."""
    noise = rng.normal(size=(num_steps + 4 * corr_steps, 2))
    kernel = np.exp(-0.5 * (np.arange(-2 * corr_steps, 2 * corr_steps + 1) / corr_steps) ** 2)
    kernel /= np.sqrt((kernel**2).sum())
    smooth = np.stack([np.convolve(noise[:, i], kernel, mode="valid")[:num_steps] for i in range(2)], axis=1)
    actions = np.stack([push_mean + 0.5 * smooth[:, 0], 0.6 * smooth[:, 1]], axis=1)
    return np.clip(actions, -1.0, 1.0)


def make_sequences(
    num_steps: int = 240, seeds: Sequence[int] = (0, 1), push: float = 0.06
) -> list[ActionSequence]:
    """The standard scripted sequences, each ``num_steps`` control steps long.

    ``push``: constant push; ``push_rotate``: push with a sinusoidal rotation (period 60 steps);
    ``pull_back``: push for half, pull back for a quarter, push again; ``random<seed>``: smooth random actions
    (fixed seeds) with a mean push of half ``push``.

    Returns:
      The sequences; each ``actions`` has shape (num_steps, 2).
    """
    t = np.arange(num_steps)
    zeros = np.zeros(num_steps)
    seqs = [
        ActionSequence("push", np.stack([np.full(num_steps, push), zeros], axis=1)),
        ActionSequence(
            "push_rotate", np.stack([np.full(num_steps, push), 0.5 * np.sin(2 * np.pi * t / 60.0)], axis=1)
        ),
    ]
    half, quarter = num_steps // 2, num_steps // 4
    pull = np.where(t < half, push, np.where(t < half + quarter, -push, push))
    seqs.append(ActionSequence("pull_back", np.stack([pull, zeros], axis=1)))
    for seed in seeds:
        rng = np.random.default_rng(seed)
        seqs.append(
            ActionSequence(f"random{seed}", _smooth_random(rng, num_steps, 0.5 * push, corr_steps=10))
        )
    return seqs


def wall_force(model: mujoco.MjModel, data: mujoco.MjData, wall_mask: np.ndarray) -> float:
    """Sum of the normal forces (N) of the active contacts with a geom in ``wall_mask`` ((ngeom,) bool)."""
    total = 0.0
    f = np.zeros(6)
    for i in range(data.ncon):
        g1, g2 = data.contact.geom1[i], data.contact.geom2[i]
        if (wall_mask[g1] or wall_mask[g2]) and data.contact.efc_address[i] >= 0:
            mujoco.mj_contactForce(model, data, i, f)
            total += abs(f[0])
    return total


def run_sequence(scene: Scene, actions: np.ndarray) -> Trajectory:
    """Run ``actions`` ((T, 2)) open-loop from the model's reset state in MuJoCo C; see ``Trajectory``."""
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    wall_mask = np.zeros(model.ngeom, bool)
    wall_mask[scene.wall_geoms] = True
    num_steps = len(actions)
    head = np.zeros((num_steps, 3))
    force = np.zeros(num_steps)
    substeps = scene.physics.substeps
    seconds, steps, diverged = 0.0, 0, False
    for k in range(num_steps):
        if not diverged:
            data.ctrl[:] = np.clip(actions[k], -1.0, 1.0)
            t0 = time.perf_counter()
            for _ in range(substeps):
                mujoco.mj_step(model, data)
            seconds += time.perf_counter() - t0
            steps += substeps
            diverged = not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all())
        if diverged:
            head[k] = head[k - 1] if k else np.nan
            force[k] = force[k - 1] if k else np.nan
        else:
            head[k] = data.site_xpos[scene.head_site]
            force[k] = wall_force(model, data, wall_mask)
    return Trajectory(
        head=head, wall_force=force, physics_steps=steps, step_seconds=seconds, diverged=diverged
    )


def reached_targets(head: np.ndarray, targets: dict[str, np.ndarray], radius: float) -> dict[str, int]:
    """Target name -> first control step at which the head ((T, 3)) is within ``radius`` of it, or -1."""
    out = {}
    for name, pos in targets.items():
        hit = np.flatnonzero(np.linalg.norm(head - np.asarray(pos)[None], axis=1) <= radius)
        out[name] = int(hit[0]) if hit.size else -1
    return out


def compare(
    ref: Trajectory, other: Trajectory, targets: dict[str, np.ndarray], success_radius: float = 0.008
) -> dict[str, float | bool]:
    """Deviation of ``other`` from ``ref`` (same sequence, same phantom).

    Returns:
      ``head_mean_mm``/``head_max_mm``: mean/max over steps of the head distance (mm); ``force_ref_mean``:
      mean reference wall force (N); ``force_mean_abs_dev``/``force_max_abs_dev``: mean/max absolute
      wall-force difference (N); ``outcome_agree``: whether the same targets were reached (within
      ``success_radius``); ``diverged``: whether ``other`` diverged.
    """
    dist = np.linalg.norm(ref.head - other.head, axis=1) * 1e3
    dforce = np.abs(ref.wall_force - other.wall_force)
    reached_ref = reached_targets(ref.head, targets, success_radius)
    reached_other = reached_targets(other.head, targets, success_radius)
    agree = all((reached_ref[t] >= 0) == (reached_other[t] >= 0) for t in targets)
    return {
        "head_mean_mm": float(np.mean(dist)),
        "head_max_mm": float(np.max(dist)),
        "force_ref_mean": float(np.mean(ref.wall_force)),
        "force_mean_abs_dev": float(np.mean(dforce)),
        "force_max_abs_dev": float(np.max(dforce)),
        "outcome_agree": bool(agree),
        "reached_ref": sorted(t for t in targets if reached_ref[t] >= 0),
        "reached_other": sorted(t for t in targets if reached_other[t] >= 0),
        "diverged": bool(other.diverged),
    }


def evaluate(
    presets: Sequence[str],
    phantoms: Sequence[str],
    sequences: Sequence[ActionSequence],
    reference: str = "exact",
    success_radius: float = 0.008,
    log=None,
) -> dict:
    """Run every sequence on every phantom in ``reference`` and each of ``presets``; compare to the reference.

    Returns:
      ``{"reference", "success_radius", "runs": [{preset, phantom, sequence, **compare(...)}], "summary":
      {preset: {head_mean_mm, head_max_mm, force_mean_abs_dev, outcome_agreement, steps_per_s, diverged,
      acceptable}}}``; ``steps_per_s`` is physics steps per second of ``mj_step`` (one thread) summed over all
      runs of the preset, ``head_mean_mm`` the mean over runs of the per-run mean deviation.
    """
    names = [reference] + [p for p in presets if p != reference]
    runs = []
    timing = {p: [0, 0.0] for p in names}
    for ph_name in phantoms:
        phantom = get_phantom(ph_name)
        scenes: dict[str, Scene] = {}
        for p in names:
            cath, phys = get_sim_preset(p)
            scenes[p] = build_scene(cath, phantom, phys)
        for seq in sequences:
            ref = None
            for p in names:
                traj = run_sequence(scenes[p], seq.actions)
                timing[p][0] += traj.physics_steps
                timing[p][1] += traj.step_seconds
                if p == reference:
                    ref = traj
                row = {"preset": p, "phantom": ph_name, "sequence": seq.name}
                row.update(compare(ref, traj, phantom.targets, success_radius))
                runs.append(row)
                if log is not None:
                    log(
                        f"{ph_name:>6} {seq.name:>11} {p:>13}: head mean {row['head_mean_mm']:6.2f} mm, max "
                        f"{row['head_max_mm']:6.2f} mm, force dev {row['force_mean_abs_dev']:.4f} N, "
                        f"{traj.physics_steps / max(traj.step_seconds, 1e-9):7.0f} steps/s"
                    )
    summary = {}
    for p in names:
        rows = [r for r in runs if r["preset"] == p]
        head_mean = float(np.mean([r["head_mean_mm"] for r in rows]))
        summary[p] = {
            "head_mean_mm": head_mean,
            "head_max_mm": float(np.max([r["head_max_mm"] for r in rows])),
            "force_ref_mean": float(np.mean([r["force_ref_mean"] for r in rows])),
            "force_mean_abs_dev": float(np.mean([r["force_mean_abs_dev"] for r in rows])),
            "outcome_agreement": float(np.mean([r["outcome_agree"] for r in rows])),
            "steps_per_s": timing[p][0] / max(timing[p][1], 1e-9),
            "control_steps_per_s": timing[p][0] / max(timing[p][1], 1e-9) / get_sim_preset(p)[1].substeps,
            "diverged": any(r["diverged"] for r in rows),
            "acceptable": head_mean < ACCEPT_MEAN_HEAD_MM and not any(r["diverged"] for r in rows),
        }
    return {"reference": reference, "success_radius": success_radius, "runs": runs, "summary": summary}


# ---------------------------------------------------------------------------------------------------------------
# Adversarial wall check: does the wall hold when the wire is pushed hard into it?

WALL_PUSH_MEAN = 0.8
"""Mean push action of the smoothed random wall sequences."""


def make_wall_sequences(
    num_steps: int = 300, seeds: Sequence[int] = (0,), flip_every: Sequence[int] = (10, 40)
) -> list[ActionSequence]:
    """Adversarial sequences that push the wire into the wall as hard as the action space allows.

    ``push_rot+`` / ``push_rot-``: full push with full rotation either way; ``push_flip<k>``: full push, full
    rotation whose sign flips every ``k`` control steps; ``rand_push<seed>``: smoothed random actions with a
    push mean of ``WALL_PUSH_MEAN`` and a full-scale rotation (clipped to [-1, 1]).

    Returns:
      The sequences; each ``actions`` has shape (num_steps, 2).
    """
    t = np.arange(num_steps)
    ones = np.ones(num_steps)
    seqs = [
        ActionSequence("push_rot+", np.stack([ones, ones], axis=1)),
        ActionSequence("push_rot-", np.stack([ones, -ones], axis=1)),
    ]
    for k in flip_every:
        sign = np.where((t // k) % 2 == 0, 1.0, -1.0)
        seqs.append(ActionSequence(f"push_flip{k}", np.stack([ones, sign], axis=1)))
    for seed in seeds:
        rng = np.random.default_rng(1000 + seed)
        a = _smooth_random(rng, num_steps, WALL_PUSH_MEAN, corr_steps=5)
        a[:, 1] = np.clip(a[:, 1] / 0.6 * 1.5, -1.0, 1.0)  # rotation at full scale
        seqs.append(ActionSequence(f"rand_push{seed}", a))
    return seqs


def lumen_segments(phantom: Phantom) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lumen as capsule segments, exactly as the navigation env's ``head_outside_lumen`` builds it.

    Returns:
      (segments (S, 2, 3), radii (S,), terminal (S, 2) bool): each consecutive pair of ``phantom.lumen`` (or
      ``centerlines``) rows with the mean of the two radii; ``terminal[s]`` marks whether the segment's start /
      end is the first / last point of its polyline (a vessel end).
    """
    segs, rads, term = [], [], []
    for cl in (phantom.lumen or phantom.centerlines).values():
        cl = np.asarray(cl, float)
        segs.append(np.stack([cl[:-1, :3], cl[1:, :3]], axis=1))
        rads.append(0.5 * (cl[:-1, 3] + cl[1:, 3]))
        t = np.zeros((len(cl) - 1, 2), bool)
        t[0, 0] = t[-1, 1] = True
        term.append(t)
    if not segs:
        raise ValueError(f"phantom {phantom.name!r} has neither lumen nor centerlines")
    return np.concatenate(segs), np.concatenate(rads), np.concatenate(term)


def depth_outside_lumen(
    points: np.ndarray, segments: np.ndarray, radii: np.ndarray, terminal: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """How far (m) each of ``points`` ((N, 3)) lies outside the lumen: min over segments of distance - radius.

    Positive means outside every segment's tube (the env's ``head_outside_lumen`` is ``depth > 0``).

    Args:
      points: (N, 3).
      segments, radii, terminal: from ``lumen_segments`` (``terminal`` None: no vessel ends known).

    Returns:
      (depth (N,) m, past_end (N,) bool): ``past_end`` is True where the nearest lumen tube is the last (or
      first) segment of a vessel and the point lies beyond that vessel end (an exit through an open end or end
      cap, not through the side wall).
    """
    p = np.asarray(points, float)[:, None, :]  # (N, 1, 3)
    a, b = segments[None, :, 0], segments[None, :, 1]  # (1, S, 3)
    ab = b - a
    t_raw = np.sum((p - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-18)
    t = np.clip(t_raw, 0.0, 1.0)
    dist = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)
    gap = dist - radii[None]
    nearest = np.argmin(gap, axis=1)
    depth = gap[np.arange(len(gap)), nearest]
    past_end = np.zeros(len(gap), bool)
    if terminal is not None:
        tn = t_raw[np.arange(len(gap)), nearest]
        past_end = (terminal[nearest, 0] & (tn < 0.0)) | (terminal[nearest, 1] & (tn > 1.0))
    return depth, past_end


@dataclasses.dataclass(frozen=True)
class WallRun:
    """One adversarial sequence in one scene, one row per control step where arrays.

    Attributes:
      depth: (T,) signed head depth outside the lumen after each control step (m; > 0: outside).
      past_end: (T,) whether the head is beyond a vessel end (see ``depth_outside_lumen``), not across a side
      wall.
      wall_force: (T,) sum of the catheter-wall normal contact forces after each control step (N).
      niter: (P,) solver iterations of every physics step (``data.solver_niter``, islands off).
      step_seconds: wall-clock seconds inside ``mj_step``.
      diverged: whether the state became non-finite (the run stops there).
    """

    depth: np.ndarray
    past_end: np.ndarray
    wall_force: np.ndarray
    niter: np.ndarray
    step_seconds: float
    diverged: bool


def run_wall_sequence(scene: Scene, actions: np.ndarray) -> WallRun:
    """Run ``actions`` ((T, 2)) open-loop in MuJoCo C from the reset state and watch the head and the wall.

    Constraint islands are disabled (on a copy of the model) so that ``solver_niter`` counts the iterations of
    one solve over the whole scene, as MJX does on the GPU.
    """
    model = copy.copy(scene.model)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    mujoco.mj_forward(model, data)
    segs, rads, term = lumen_segments(scene.phantom)
    wall_mask = np.zeros(model.ngeom, bool)
    wall_mask[scene.wall_geoms] = True
    num_steps = len(actions)
    heads = np.full((num_steps, 3), np.nan)
    force = np.full(num_steps, np.nan)
    niter: list[int] = []
    seconds, diverged = 0.0, False
    for k in range(num_steps):
        data.ctrl[:] = np.clip(actions[k], -1.0, 1.0)
        for _ in range(scene.physics.substeps):
            t0 = time.perf_counter()
            mujoco.mj_step(model, data)
            seconds += time.perf_counter() - t0
            niter.append(int(data.solver_niter[0]))
        if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
            diverged = True
            break
        heads[k] = data.site_xpos[scene.head_site]
        force[k] = wall_force(model, data, wall_mask)
    done = np.isfinite(heads[:, 0])
    depth, past_end = np.full(num_steps, np.nan), np.zeros(num_steps, bool)
    depth[done], past_end[done] = depth_outside_lumen(heads[done], segs, rads, term)
    return WallRun(
        depth=depth,
        past_end=past_end,
        wall_force=force,
        niter=np.asarray(niter),
        step_seconds=seconds,
        diverged=diverged,
    )


def summarise_wall_runs(runs: Sequence[WallRun], substeps: int) -> dict[str, float | int | bool]:
    """Aggregate ``WallRun`` s of one preset (all phantoms and sequences).

    Returns:
      ``runs``, ``runs_outside`` (runs with the head outside the lumen at some step, the env's definition),
      ``runs_wall`` (runs where it crossed a side wall: outside and not past a vessel end; a diverged run
      counts), ``steps``, ``steps_outside``, ``steps_wall``, ``max_depth_mm`` / ``max_wall_depth_mm``
      (deepest head position outside the lumen / across a side wall; 0 if never), ``force_mean`` /
      ``force_p99`` / ``force_max`` (N, over all steps), ``niter_mean`` / ``niter_max``,
      ``ms_per_control_step`` (MuJoCo C, one thread), ``diverged``, ``holds`` (no side-wall crossing, no
      divergence).
    """
    depth = np.concatenate([r.depth for r in runs])
    through = np.concatenate([(r.depth > 0) & ~r.past_end for r in runs])
    force = np.concatenate([r.wall_force for r in runs])
    niter = np.concatenate([r.niter for r in runs])
    ok = np.isfinite(depth)
    outside = [bool(np.nanmax(r.depth, initial=-np.inf) > 0) for r in runs]
    wall = [bool(r.diverged or np.any((r.depth > 0) & ~r.past_end)) for r in runs]
    seconds = sum(r.step_seconds for r in runs)
    physics_steps = len(niter)
    return {
        "runs": len(runs),
        "runs_outside": int(sum(outside)),
        "steps": int(ok.sum()),
        "runs_wall": int(sum(wall)),
        "steps_outside": int((depth[ok] > 0).sum()),
        "steps_wall": int(through[ok].sum()),
        "max_depth_mm": float(max(np.max(depth[ok], initial=0.0), 0.0) * 1e3),
        "max_wall_depth_mm": float(max(np.max(depth[ok & through], initial=0.0), 0.0) * 1e3),
        "force_mean": float(np.mean(force[ok])) if ok.any() else float("nan"),
        "force_p99": float(np.percentile(force[ok], 99)) if ok.any() else float("nan"),
        "force_max": float(np.max(force[ok])) if ok.any() else float("nan"),
        "niter_mean": float(np.mean(niter)) if len(niter) else float("nan"),
        "niter_max": int(np.max(niter)) if len(niter) else 0,
        "ms_per_control_step": 1e3 * seconds / max(physics_steps / substeps, 1e-9),
        "diverged": any(r.diverged for r in runs),
        "holds": not any(wall),
    }


def wall_check(
    presets: Sequence[str | tuple[str, CatheterConfig, PhysicsConfig]],
    phantoms: Sequence[str | Phantom],
    sequences: Sequence[ActionSequence],
    log=None,
) -> dict:
    """Run the adversarial ``sequences`` on every phantom in every preset and summarise per preset.

    Args:
      presets: preset names, or ``(name, catheter, physics)`` triples for candidates not in ``SIM_PRESETS``.
      phantoms: phantom names or phantoms (e.g. one built with thicker staves).
      sequences: e.g. ``make_wall_sequences()``.
      log: optional ``print``-like callable for one line per run.

    Returns:
      ``{"runs": [{preset, phantom, sequence, outside_steps, max_depth_mm, force_max, niter_max}], "summary":
      {preset: summarise_wall_runs(...)}}``.
    """
    named = [(p, *get_sim_preset(p)) if isinstance(p, str) else tuple(p) for p in presets]
    rows, by_preset = [], {name: [] for name, _, _ in named}
    for ph in phantoms:
        phantom = get_phantom(ph)
        ph_name = phantom.name
        for name, cath, phys in named:
            scene = build_scene(cath, phantom, phys)
            for seq in sequences:
                run = run_wall_sequence(scene, seq.actions)
                by_preset[name].append(run)
                row = {"preset": name, "phantom": ph_name, "sequence": seq.name}
                row.update(summarise_wall_runs([run], phys.substeps))
                rows.append(row)
                if log is not None:
                    log(
                        f"{ph_name:>6} {seq.name:>11} {name:>16}: outside {row['steps_outside']:3d}/"
                        f"{row['steps']:3d} steps (through wall {row['steps_wall']:3d}, "
                        f"{row['max_wall_depth_mm']:5.2f} mm), force max "
                        f"{row['force_max']:7.2f} N, niter mean {row['niter_mean']:5.1f} max {row['niter_max']:3d}, "
                        f"{row['ms_per_control_step']:6.2f} ms/ctrl{' DIVERGED' if row['diverged'] else ''}"
                    )
    summary = {name: summarise_wall_runs(by_preset[name], phys.substeps) for name, _, phys in named}
    return {"runs": rows, "summary": summary}
