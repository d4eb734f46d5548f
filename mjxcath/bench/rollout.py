"""MuJoCo C's batched ``mujoco.rollout`` as a baseline and a reference: start states, controls held over the
substeps of a control step, the head by MuJoCo C's kinematics, and a timed rollout from a warmed GPU state."""

from __future__ import annotations

import time
from typing import Any

import mujoco
import mujoco.rollout
import numpy as np

from mjxcath.sim.scene import Scene

FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS
"""The state ``mujoco.rollout`` starts from (time, qpos, qvel, act, mocap, ...)."""

WARM_FIELDS = ("qpos", "qvel", "act", "mocap_pos", "mocap_quat", "time", "qacc_warmstart")
"""The ``mjx.Data`` fields of a warmed batch that make the physics state (with the solver's warm start)."""


def full_state(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """``mjSTATE_FULLPHYSICS`` of ``d``: float64 (nstate,)."""
    state = np.zeros(mujoco.mj_stateSize(m, FULLPHYSICS))
    mujoco.mj_getState(m, d, state, FULLPHYSICS)
    return state


def initial_state(m: mujoco.MjModel) -> np.ndarray:
    """``full_state`` of the model's initial configuration."""
    return full_state(m, mujoco.MjData(m))


def full_states_of_fields(m: mujoco.MjModel, fields: dict[str, Any]) -> np.ndarray:
    """``full_state`` (batch, nstate) of a batch given as ``mjx.Data``-like fields: ``qpos``, ``qvel``, ``act``,
    ``mocap_pos``, ``mocap_quat`` (batch, ...) and ``time`` (batch,)."""
    d = mujoco.MjData(m)
    batch = np.shape(fields["qpos"])[0]
    states = np.zeros((batch, mujoco.mj_stateSize(m, FULLPHYSICS)))
    for i in range(batch):
        for name in ("qpos", "qvel", "act", "mocap_pos", "mocap_quat"):
            getattr(d, name)[:] = np.asarray(fields[name][i]).reshape(getattr(d, name).shape)
        d.time = float(fields["time"][i])
        states[i] = full_state(m, d)
    return states


def start_of_env(env: Any, data: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """``(states (batch, nstate) mjSTATE_FULLPHYSICS, solver warm start (batch, nv) or None)`` of a batched
    physics state of the navigation env ``env``, for ``mujoco.rollout`` to go on from: MuJoCo C's own state
    (``impl="c"``) or an ``mjx.Data``'s fields."""
    m = env.mj_model
    if env.impl == "c":
        from mjxcath.sim.mujoco_c import STATE_SPEC

        bits = np.ascontiguousarray(np.asarray(data.state))
        raw = bits.view(np.float64).reshape(bits.shape[0], -1)
        mocap = np.asarray(data.mocap_pos, np.float64)
        d = mujoco.MjData(m)
        states, warm = [], []
        for i in range(raw.shape[0]):
            mujoco.mj_setState(m, d, raw[i], STATE_SPEC)
            d.mocap_pos[:] = mocap[i]
            states.append(full_state(m, d))
            warm.append(d.qacc_warmstart.copy())
        return np.stack(states), np.stack(warm)
    fields = {k: np.asarray(getattr(data, k)) for k in WARM_FIELDS if k != "qacc_warmstart"}
    warm = getattr(data, "qacc_warmstart", None)
    return full_states_of_fields(m, fields), (None if warm is None else np.asarray(warm, np.float64))


def held_controls(ctrl: np.ndarray, substeps: int) -> np.ndarray:
    """Controls per env and control step (batch, T, nu), each held for ``substeps`` physics steps:
    float64 (batch, T * substeps, nu), the layout ``mujoco.rollout`` takes."""
    return np.repeat(ctrl, substeps, axis=1).astype(np.float64)


def head_from_qpos(
    m: mujoco.MjModel, head_site: int, qpos: Any, mocap_pos: Any, mocap_quat: Any
) -> np.ndarray:
    """Head position (3,) of the state (qpos, mocap) by MuJoCo C's kinematics."""
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = qpos, mocap_pos, mocap_quat
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[head_site].copy()


def reference_heads(scene: Scene, ctrl: np.ndarray, nthread: int) -> np.ndarray:
    """Head positions (k, 3) by MuJoCo C after the controls ``ctrl`` (T, k, nu) from the initial state."""
    m, k = scene.model, ctrl.shape[1]
    control = held_controls(np.swapaxes(ctrl, 0, 1), scene.physics.substeps)  # (k, T * sub, nu)
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    state, _ = mujoco.rollout.rollout(m, datas, np.repeat(initial_state(m)[None], k, axis=0), control)
    d = mujoco.MjData(m)
    heads = []
    for i in range(k):
        mujoco.mj_setState(m, d, state[i, -1], FULLPHYSICS)
        heads.append(head_from_qpos(m, scene.head_site, d.qpos, d.mocap_pos, d.mocap_quat))
    return np.stack(heads)


def rollout_baseline(
    row: dict[str, Any],
    scene: Scene,
    controls: np.ndarray,
    steps: int,
    warm: dict[str, Any] | None,
    nthread: int,
    budget: float,
) -> dict[str, Any]:
    """``mujoco.rollout`` on ``nthread`` threads over ``steps`` control steps, timed into ``row``.

    Args:
      row: the measurement's row so far; updated and returned.
      scene: the scene of the batch.
      controls: (T, batch, nu) controls of the whole run; the rollout takes ``steps`` of them from where the warmed
        state stopped.
      steps: control steps timed.
      warm: ``WARM_FIELDS`` -> (batch, ...) arrays of a GPU run, with ``t_start`` (control steps it ran) and
        ``variant``; None: the initial state, controls from step 0.
      nthread: threads of the rollout pool.
      budget: seconds of the timed rollout: fewer envs than the batch when it would take longer.
    """
    m, sub, batch = scene.model, scene.physics.substeps, controls.shape[1]
    if warm is None:  # no GPU run of this pair: the initial state, controls from step 0
        states, warmstart, t_start = np.repeat(initial_state(m)[None], batch, axis=0), None, 0
        row["start"] = "initial state (no GPU run of this pair)"
    else:
        states = full_states_of_fields(m, warm)
        warmstart, t_start = warm["qacc_warmstart"].astype(np.float64), warm["t_start"]
        row["start"] = f"warmed GPU state of {warm['variant']} after {t_start} control steps"
    ctrl = controls[t_start : t_start + steps]  # (steps, batch, nu)
    control = held_controls(np.swapaxes(ctrl, 0, 1), sub)  # (batch, steps * sub, nu)
    with mujoco.rollout.Rollout(nthread=nthread) as pool:
        datas = [mujoco.MjData(m) for _ in range(nthread)]
        n = min(batch, nthread)
        ws = None if warmstart is None else warmstart[:n]
        t0 = time.perf_counter()
        pool.rollout(m, datas, states[:n], control[:n, :sub], initial_warmstart=ws)  # probe: 1 control step
        probe = time.perf_counter() - t0
        env_steps_per_s = n / max(probe, 1e-9)  # control steps of single envs per second
        fit = int(budget * env_steps_per_s / steps) // nthread * nthread
        n = max(min(batch, nthread), min(batch, fit))
        ws = None if warmstart is None else warmstart[:n]
        t0 = time.perf_counter()
        pool.rollout(m, datas, states[:n], control[:n], initial_warmstart=ws)
        wall = time.perf_counter() - t0
    rate = n * steps / wall
    row.update(
        envs_measured=n,
        steps=steps,
        wall_s=wall,
        control_steps_per_s=rate,
        physics_steps_per_s=rate * sub,
        ms_per_control_step=1e3 * wall / steps,
    )
    return row
