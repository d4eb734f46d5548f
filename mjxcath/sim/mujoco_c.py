"""MuJoCo C as a batched physics backend inside ``jit``: ``impl="c"``.

The whole batch of envs steps in ONE host callback per env step (``jax.pure_callback`` with
``vmap_method="expand_dims"``, so ``jax.vmap(env.step)`` hands the callback every env at once). The callback
hands the batch to a pool of threads, each with its own ``MjData`` taking the next env as it finishes one
(``mj_step`` releases the GIL, so all host cores work), and returns the new states with the ``Readout`` the env needs: joint state,
head, catheter capsule poses and the wall contacts from MuJoCo C's own ``d.contact`` / ``d.efc_force`` arrays.

The physics state stays exact: a ``CData`` holds MuJoCo's float64 integration state (``mjSTATE_FULLPHYSICS`` and
the solver warm start) as its raw bits in uint32, so an env stepped through JAX is bit-for-bit the same as the
same model stepped by ``mj_step`` in a loop (tested), and checkpoints, auto-reset (``where``) and vmapped
learners treat it as any other pytree. The insertion point (``mocap_pos``) and the control travel beside it.

MuJoCo's automatic reset on a bad acceleration is switched off on the backend's own copy of the model
(``mjDSBL_AUTORESET``), so a diverging state shows as non-finite, as under MJX, and the env resets it.

With a ``PhantomPool`` the stepper holds one model per phantom (same layout, so one ``MjData`` per thread serves
them all) and steps each env with the model of its ``arch`` index, passed beside the state.
"""

from __future__ import annotations

import copy
import os
import threading
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjxcath.sim.backends import Readout, readout_of_mjdata
from mjxcath.sim.contacts import WallRange, wall_contacts_c
from mjxcath.sim.pool import PhantomPool
from mjxcath.sim.scene import Scene

#: MuJoCo state saved per env: the full physics state and the solver's warm start.
STATE_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS) | int(mujoco.mjtState.mjSTATE_WARMSTART)
_CAPACITY_WARNINGS = (int(mujoco.mjtWarning.mjWARN_CONTACTFULL), int(mujoco.mjtWarning.mjWARN_CNSTRFULL))


@struct.dataclass
class CData:
    """One env's MuJoCo C physics state (a pytree of JAX arrays)."""

    state: jax.Array
    """(2 * nstate,) uint32: the float64 bits of ``mj_getState(..., STATE_SPEC)``."""
    mocap_pos: jax.Array
    """(nmocap, 3) float32: the insertion point (the catheter mount)."""
    readout: Readout
    """What the last step (or reset) computed."""

    @property
    def qpos(self) -> jax.Array:
        """Joint positions (float32)."""
        return self.readout.qpos

    @property
    def qvel(self) -> jax.Array:
        """Joint velocities (float32)."""
        return self.readout.qvel


def f32_to_f64_bits(x: jax.Array) -> jax.Array:
    """The float64 bits of float32 values, as uint32 pairs ``(..., 2)`` (little-endian: low word first), exact
    for zero and normal numbers (subnormal float32 values become zero). Lets JAX write a float32 value into the
    float64 state without x64 mode."""
    u = jax.lax.bitcast_convert_type(x.astype(jnp.float32), jnp.uint32)
    sign = u & jnp.uint32(0x80000000)
    exp = (u >> 23) & jnp.uint32(0xFF)
    mant = u & jnp.uint32(0x7FFFFF)
    normal = (exp > 0) & (exp < 255)
    hi = jnp.where(normal, sign | ((exp + jnp.uint32(896)) << 20) | (mant >> 3), sign)
    hi = jnp.where(exp == 255, sign | jnp.uint32(0x7FF00000) | (mant >> 3), hi)  # inf / nan
    lo = jnp.where(normal | (exp == 255), (mant & jnp.uint32(7)) << 29, jnp.uint32(0))
    return jnp.stack([lo, hi], axis=-1)


def default_num_threads() -> int:
    """All host cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _stepper_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of ``model`` with MuJoCo's automatic reset switched off."""
    model = copy.deepcopy(model)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    return model


class HostStepper:
    """Steps batches of envs of one model (or of a pool's models) with MuJoCo C on a thread pool (host side,
    NumPy in and out)."""

    def __init__(self, scene: Scene, num_threads: int | None = None, pool: PhantomPool | None = None) -> None:
        self.scene = scene
        scenes = (scene,) if pool is None else pool.scenes
        self.models = [_stepper_model(s.model) for s in scenes]
        self.model = self.models[0]
        sizes = {(m.nq, m.nv, m.ngeom, m.nbody, m.njmax, m.nconmax, m.narena) for m in self.models}
        if len(sizes) != 1:
            raise ValueError(
                f"the pool's models differ in size (nq, nv, ngeom, nbody, njmax, nconmax, narena): {sizes}"
            )
        self.num_threads = max(1, num_threads or default_num_threads())
        self.nstate = mujoco.mj_stateSize(self.model, STATE_SPEC)
        self.substeps = scene.physics.substeps
        self._walls = WallRange.of(scene.wall_geoms)
        self._datas = [mujoco.MjData(self.model) for _ in range(self.num_threads)]
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self._lock = threading.Lock()  # one batch at a time per stepper (its MjData are shared)

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """``(state (nstate,) float64, mocap_pos (nmocap, 3))`` of the model's initial configuration."""
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        s = np.empty(self.nstate)
        mujoco.mj_getState(self.model, d, s, STATE_SPEC)
        return s, d.mocap_pos.copy()

    def _outputs(self, n: int) -> dict[str, np.ndarray]:
        m, links = self.model, len(self.scene.catheter_geoms)
        return {
            "state": np.empty((n, self.nstate)),
            "qpos": np.empty((n, m.nq), np.float32),
            "qvel": np.empty((n, m.nv), np.float32),
            "head": np.empty((n, 3), np.float32),
            "cath_pos": np.empty((n, links, 3), np.float32),
            "cath_axis": np.empty((n, links, 3), np.float32),
            "scalars": np.empty((n, 5), np.float32),
            "finite": np.empty((n,), bool),
        }

    def _run_env(self, d: mujoco.MjData, i: int, state, mocap, ctrl, out, substeps: int, arch=None) -> None:
        m, sc = (self.model if arch is None else self.models[arch[i]]), self.scene
        mujoco.mj_setState(m, d, state[i], STATE_SPEC)
        d.mocap_pos[:] = mocap[i]
        if substeps:
            d.ctrl[:] = ctrl[i]
            full = [d.warning[w].number for w in _CAPACITY_WARNINGS]
            mujoco.mj_step(m, d, substeps)  # one call: the GIL is released for all substeps
            overflow = [d.warning[w].number for w in _CAPACITY_WARNINGS] != full
        else:
            mujoco.mj_forward(m, d)
            overflow = False
        mujoco.mj_getState(m, d, out["state"][i], STATE_SPEC)
        out["qpos"][i] = d.qpos
        out["qvel"][i] = d.qvel
        out["head"][i] = d.site_xpos[sc.head_site]
        g = sc.catheter_geoms
        out["cath_pos"][i] = d.geom_xpos[g]
        out["cath_axis"][i] = d.geom_xmat[g][:, [2, 5, 8]]  # row-major 3x3: the z column
        force, max_force, count = wall_contacts_c(d, self._walls)
        out["scalars"][i] = (force, max_force, count, float(overflow), np.linalg.norm(d.qfrc_constraint[:3]))
        out["finite"][i] = np.isfinite(out["state"][i]).all()

    def run(
        self, state: np.ndarray, mocap: np.ndarray, ctrl: np.ndarray | None, arch: np.ndarray | None = None
    ) -> dict[str, np.ndarray]:
        """Step (``ctrl`` given: ``substeps`` steps) or only ``mj_forward`` (``ctrl`` None) every env.

        Args:
          state: (N, nstate) float64 states; mocap: (N, nmocap, 3); ctrl: (N, nu) or None; arch: (N,) index of
            each env's model in a pool (None: the one model).
        Returns:
          ``state`` (N, nstate) float64 and the readout arrays (``qpos`` ... ``finite``), see ``_outputs``.
        """
        n = state.shape[0]
        out = self._outputs(n)
        substeps = 0 if ctrl is None else self.substeps
        with self._lock:
            if self._pool is None or n == 1:
                for i in range(n):
                    self._run_env(self._datas[0], i, state, mocap, ctrl, out, substeps, arch)
            else:
                # each thread takes the next env as it finishes one (envs in contact step slower): no thread
                # idles at the end of the batch while the other still has a fixed share left. Every env's
                # state (with the solver's warm start) is restored whole, so which MjData steps it is immaterial.
                todo = iter(range(n))

                def work(k: int) -> None:
                    for i in todo:
                        self._run_env(self._datas[k], i, state, mocap, ctrl, out, substeps, arch)

                list(self._pool.map(work, range(min(n, self.num_threads))))
        return out


class CBackend:
    """MuJoCo C physics for the env (``impl="c"``); the physics state is a ``CData``."""

    impl = "c"

    def __init__(self, scene: Scene, num_threads: int | None = None, pool: PhantomPool | None = None) -> None:
        self.scene = scene
        self.pooled = pool is not None
        self.host = HostStepper(scene, num_threads, pool)
        s0, mocap0 = self.host.initial_state()
        self._state0 = jnp.asarray(s0.view(np.uint32))
        self._mocap0 = jnp.asarray(mocap0, jnp.float32)
        m = scene.model
        links = len(scene.catheter_geoms)
        f32 = jnp.float32
        self._readout_shape = Readout(
            qpos=jax.ShapeDtypeStruct((m.nq,), f32),
            qvel=jax.ShapeDtypeStruct((m.nv,), f32),
            head=jax.ShapeDtypeStruct((3,), f32),
            cath_pos=jax.ShapeDtypeStruct((links, 3), f32),
            cath_axis=jax.ShapeDtypeStruct((links, 3), f32),
            wall_force=jax.ShapeDtypeStruct((), f32),
            max_contact_force=jax.ShapeDtypeStruct((), f32),
            num_contacts=jax.ShapeDtypeStruct((), f32),
            overflow=jax.ShapeDtypeStruct((), f32),
            force_proxy=jax.ShapeDtypeStruct((), f32),
            finite=jax.ShapeDtypeStruct((), jnp.bool_),
        )

    # ------------------------------------------------------------------ host side
    def _host(
        self, state: np.ndarray, mocap: np.ndarray, ctrl: np.ndarray | None, arch: np.ndarray | None = None
    ):
        """Callback body: any leading batch dims (vmap's ``expand_dims``; unbatched inputs have size-1 dims)."""
        lead = np.broadcast_shapes(
            state.shape[:-1],
            mocap.shape[:-2],
            () if ctrl is None else ctrl.shape[:-1],
            () if arch is None else arch.shape,
        )
        n = int(np.prod(lead))
        s = np.ascontiguousarray(np.broadcast_to(state, (*lead, state.shape[-1]))).reshape(n, -1)
        mo = (
            np.broadcast_to(mocap, (*lead, *mocap.shape[-2:]))
            .reshape(n, *mocap.shape[-2:])
            .astype(np.float64)
        )
        c = None if ctrl is None else np.broadcast_to(ctrl, (*lead, ctrl.shape[-1])).reshape(n, -1)
        a = None if arch is None else np.broadcast_to(arch, lead).reshape(n)
        out = self.host.run(s.view(np.float64), mo, c, a)
        sc = out["scalars"]
        ro = Readout(
            qpos=out["qpos"],
            qvel=out["qvel"],
            head=out["head"],
            cath_pos=out["cath_pos"],
            cath_axis=out["cath_axis"],
            wall_force=sc[:, 0],
            max_contact_force=sc[:, 1],
            num_contacts=sc[:, 2],
            overflow=sc[:, 3],
            force_proxy=sc[:, 4],
            finite=out["finite"],
        )
        ro = jax.tree.map(lambda x: x.reshape((*lead, *x.shape[1:])), ro)
        return out["state"].view(np.uint32).reshape((*lead, -1)), ro

    def _call(
        self, state: jax.Array, mocap: jax.Array, ctrl: jax.Array | None, arch: jax.Array | None = None
    ):
        shapes = (jax.ShapeDtypeStruct(state.shape, jnp.uint32), self._readout_shape)
        if self.pooled and arch is None:
            raise ValueError("a backend with a phantom pool needs the env's arch index")
        args = (
            (state, mocap)
            + (() if ctrl is None else (ctrl,))
            + (() if arch is None else (arch.astype(jnp.int32),))
        )

        def fn(s, mo, *rest):
            c = rest[0] if ctrl is not None else None
            return self._host(s, mo, c, rest[-1] if arch is not None else None)

        return jax.pure_callback(fn, shapes, *args, vmap_method="expand_dims")

    # ------------------------------------------------------------------ backend contract
    def _initial_state(self, qpos: jax.Array | None) -> jax.Array:
        """The initial state bits, with ``qpos`` (nq,) float32 written in (None: the model's qpos0)."""
        if qpos is None:
            return self._state0
        nq = self.scene.model.nq
        bits = f32_to_f64_bits(qpos).reshape(2 * nq)
        return self._state0.at[2 : 2 + 2 * nq].set(bits)  # mjSTATE_FULLPHYSICS: time, then qpos

    def reset_unsettled(
        self,
        mocap_pos: jax.Array,
        readout: Readout,
        qpos: jax.Array | None = None,
        arch: jax.Array | None = None,
    ) -> CData:
        """Initial state with the mount at ``mocap_pos`` (and joints at ``qpos``) without a host call;
        ``readout`` (the initial readout moved to that configuration) stands in until the next step. The state
        is the same in every phantom of a pool (``arch`` is not needed)."""
        del arch
        state = self._initial_state(qpos)
        return CData(state=state, mocap_pos=mocap_pos.astype(jnp.float32), readout=readout)

    def reset(
        self, mocap_pos: jax.Array, qpos: jax.Array | None = None, arch: jax.Array | None = None
    ) -> CData:
        """Initial state with kinematics (``mj_forward`` on the host, in the pool's phantom ``arch``)."""
        mocap_pos = mocap_pos.astype(jnp.float32)
        state, ro = self._call(self._initial_state(qpos), mocap_pos, None, arch)
        return CData(state=state, mocap_pos=mocap_pos, readout=ro)

    def step(self, d: CData, ctrl: jax.Array, arch: jax.Array | None = None) -> CData:
        """``substeps`` physics steps with control ``ctrl`` (one host callback for the whole vmapped batch), in
        the pool's phantom ``arch``."""
        state, ro = self._call(d.state, d.mocap_pos, ctrl.astype(jnp.float32), arch)
        return d.replace(state=state, readout=ro)

    @staticmethod
    def readout(d: CData) -> Readout:
        """The readout the last host call computed."""
        return d.readout

    def initial_readout(self) -> Readout:
        """Readout of the straight initial wire at the model's insertion point."""
        d = mujoco.MjData(self.host.model)
        mujoco.mj_forward(self.host.model, d)
        return readout_of_mjdata(self.scene, d)

    @staticmethod
    def where(mask: jax.Array, a: CData, b: CData) -> CData:
        """``a`` where ``mask`` else ``b``."""
        return jax.tree.map(lambda x, y: jnp.where(mask, x, y), a, b)
