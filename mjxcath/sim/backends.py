"""Physics backends behind the navigation env: MJX (``impl="jax"`` / ``"warp"``) and MuJoCo C (``impl="c"``).

The env never reads a backend's physics state directly; it asks its backend for a ``Readout`` (joint state,
head position, catheter capsule poses, wall contacts, finiteness), so the same env code, auto-reset, metrics,
renderer and learners run on all three. Every backend method is pure and jittable and works on ONE env;
``jax.vmap`` batches it (MuJoCo C turns the vmapped call into one host callback for the whole batch).

| method | what |
|---|---|
| ``reset(mocap_pos, qpos, arch)`` | physics state of a fresh episode (joints at ``qpos``, None: the model's ``qpos0``), kinematics computed (``mj_forward``) |
| ``reset_unsettled(mocap_pos, readout, qpos, arch)`` | the same without kinematics, for the auto-reset inside ``step``: ``readout`` is the env's (the initial readout translated by the insertion offset) |
| ``step(data, ctrl, arch)`` | ``substeps`` physics steps with the same control |
| ``readout(data)`` | the ``Readout`` of a state |
| ``where(mask, a, b)`` | ``a`` where ``mask`` else ``b`` (auto-reset) |

With a ``PhantomPool`` (``mjxcath.sim.pool``) a backend steps each env in the pool's phantom ``arch`` (an int32
index per env; None without a pool): MJX sets the wall rows of its model per env, MuJoCo C steps the env with
that phantom's ``MjModel``. MuJoCo Warp computes the poses of the world's own geoms (the walls) once, in the
data it starts from, so the MJX backend also writes the phantom's wall poses into every reset state.

Backends: ``MJXBackend`` here, ``mjxcath.sim.mujoco_c.CBackend``; ``make_backend(scene, impl, num_envs)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjxcath.sim import contacts, mass_matrix
from mjxcath.sim.physics import IMPLS, check_backend
from mjxcath.sim.pool import PhantomPool
from mjxcath.sim.scene import Scene


@struct.dataclass
class Readout:
    """What the env reads of one physics state (float32 unless noted).

    Kinematic fields (``head``, ``cath_pos``, ``cath_axis``) are those MuJoCo computed at the start of the
    state's last physics step (as ``mjx.Data.site_xpos`` after ``mjx.step``), the same for every backend.
    """

    qpos: jax.Array
    """(nq,) joint positions."""
    qvel: jax.Array
    """(nv,) joint velocities."""
    head: jax.Array
    """(3,) position of the catheter head site."""
    cath_pos: jax.Array
    """(n_links, 3) centres of the catheter capsules."""
    cath_axis: jax.Array
    """(n_links, 3) unit axes of the catheter capsules."""
    wall_force: jax.Array
    """Sum of the normal forces of the catheter-wall contacts (N)."""
    max_contact_force: jax.Array
    """Largest single catheter-wall contact force (N)."""
    num_contacts: jax.Array
    """Active catheter-wall contacts."""
    overflow: jax.Array
    """1 if contact or constraint capacity overflowed (contacts were dropped)."""
    force_proxy: jax.Array
    """CathSim's force proxy: norm of the constraint force on the first three DOFs."""
    finite: jax.Array
    """bool: the state is finite (the simulation did not diverge)."""

    def translated(self, offset: jax.Array) -> Readout:
        """The readout of the same wire moved rigidly by ``offset`` (3,)."""
        return self.replace(head=self.head + offset, cath_pos=self.cath_pos + offset)


class MJXBackend:
    """MJX physics (``impl="jax"`` or ``"warp"``); the physics state is an ``mjx.Data``."""

    def __init__(self, scene: Scene, impl: str, num_envs: int = 1, pool: PhantomPool | None = None) -> None:
        phys = scene.physics
        check_backend(
            phys, impl, has_mesh_walls=bool(scene.phantom.meshes), requires_impl=scene.phantom.requires_impl
        )
        self.scene, self.impl = scene, impl
        m = scene.model
        if impl == "warp":  # with the mass-matrix factorisation that ``physics.mass_matrix`` chooses
            self.mjx_model = mass_matrix.put_model_warp(m, phys)
            self._data0 = mass_matrix.make_data_warp(m, phys, num_envs)
            mass_matrix.check_layout(self.mjx_model, self._data0)
        else:
            self.mjx_model = mjx.put_model(m, impl=impl)
            self._data0 = mjx.make_data(m, impl=impl)
        contacts.check_mjx_fields(self._data0, impl)
        self._walls = contacts.WallRange.of(scene.wall_geoms)
        self._mount_body = m.body_mocapid.tolist().index(scene.mount_mocap)
        self._pool_fields = self._wall_pose = None
        if pool is not None:  # (K, ...) in the MJX model's layout of each field
            self._pool_fields = {
                f: jnp.asarray(v).reshape((len(pool), *getattr(self.mjx_model, f).shape))
                for f, v in pool.fields.items()
            }
            walls = scene.wall_geoms
            poses = []
            for sc in pool.scenes:  # the world-frame wall poses of each phantom
                dk = mujoco.MjData(sc.model)
                mujoco.mj_kinematics(sc.model, dk)
                poses.append((dk.geom_xpos[walls], dk.geom_xmat[walls]))
            self._wall_pose = (
                jnp.asarray(np.stack([p for p, _ in poses]), self._data0.geom_xpos.dtype),
                jnp.asarray(np.stack([x for _, x in poses]), self._data0.geom_xmat.dtype).reshape(
                    (len(pool), len(walls), *self._data0.geom_xmat.shape[1:])
                ),
            )

    @staticmethod
    def _check_arch(arch: jax.Array | None) -> None:
        if arch is None:
            raise ValueError("a backend with a phantom pool needs the env's arch index")

    def _model_for(self, d: mjx.Data, arch: jax.Array | None = None) -> mjx.Model:
        """The MJX model for this env's insertion point and phantom.

        MuJoCo C and MJX-warp move the children of a mocap body with ``mocap_pos``; MJX ``impl="jax"`` only moves
        the mocap body itself, so there the mount's ``body_pos`` model field is set per env (a batched model leaf
        under vmap). With a pool, the wall geoms' fields are those of the pool's phantom ``arch``.
        """
        mx = self.mjx_model
        if self._pool_fields is not None:
            self._check_arch(arch)
            mx = mx.replace(**{f: v[arch] for f, v in self._pool_fields.items()})
        if self.impl != "jax":
            return mx
        pos = d.mocap_pos[self.scene.mount_mocap].astype(mx.body_pos.dtype)
        return mx.replace(body_pos=mx.body_pos.at[self._mount_body].set(pos))

    def reset_unsettled(
        self,
        mocap_pos: jax.Array,
        readout: Readout | None = None,
        qpos: jax.Array | None = None,
        arch: jax.Array | None = None,
    ) -> mjx.Data:
        """Initial state with the mount at ``mocap_pos`` (nmocap, 3) and joints at ``qpos`` (None: ``qpos0``),
        in the pool's phantom ``arch``, no kinematics (the next ``mjx.step`` computes them; ``readout`` is not
        needed)."""
        del readout
        d = self._data0.replace(mocap_pos=mocap_pos.astype(self._data0.mocap_pos.dtype))
        if self._wall_pose is not None:
            self._check_arch(arch)
            lo, hi = self._walls
            d = d.replace(
                geom_xpos=d.geom_xpos.at[lo:hi].set(self._wall_pose[0][arch]),
                geom_xmat=d.geom_xmat.at[lo:hi].set(self._wall_pose[1][arch]),
            )
        return d if qpos is None else d.replace(qpos=qpos.astype(d.qpos.dtype))

    def reset(
        self, mocap_pos: jax.Array, qpos: jax.Array | None = None, arch: jax.Array | None = None
    ) -> mjx.Data:
        """Initial state with kinematics (in the pool's phantom ``arch``)."""
        d = self.reset_unsettled(mocap_pos, qpos=qpos, arch=arch)
        return mjx.forward(self._model_for(d, arch), d)

    def step(self, d: mjx.Data, ctrl: jax.Array, arch: jax.Array | None = None) -> mjx.Data:
        """``substeps`` physics steps with control ``ctrl`` (in the pool's phantom ``arch``)."""
        d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
        mx = self._model_for(d, arch)
        d, _ = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=self.scene.physics.substeps)
        return d

    def readout(self, d: mjx.Data) -> Readout:
        """The env's view of ``d``."""
        sc = self.scene
        if self.impl == "warp":
            wall = contacts.wall_contacts_warp(d, self._walls)
        else:
            wall = contacts.wall_contacts_jax(d, self._walls, sc.physics.condim)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        g = sc.catheter_geoms
        return Readout(
            qpos=f32(d.qpos),
            qvel=f32(d.qvel),
            head=f32(d.site_xpos[sc.head_site]),
            cath_pos=f32(d.geom_xpos[g]),
            cath_axis=f32(jnp.reshape(d.geom_xmat[g], (-1, 3, 3))[:, :, 2]),
            wall_force=f32(wall.force),
            max_contact_force=f32(wall.max_force),
            num_contacts=f32(wall.count),
            overflow=f32(wall.overflow),
            force_proxy=f32(jnp.linalg.norm(d.qfrc_constraint[:3])),
            finite=jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)),
        )

    def initial_readout(self) -> Readout:
        """Readout of the straight initial wire at the model's insertion point (computed once)."""
        d = mujoco.MjData(self.scene.model)
        mujoco.mj_forward(self.scene.model, d)
        return readout_of_mjdata(self.scene, d)

    @staticmethod
    def where(mask: jax.Array, a: mjx.Data, b: mjx.Data) -> mjx.Data:
        """``a`` where ``mask`` else ``b`` (MJX-warp data need ``Data.where``, not a tree map)."""
        return b.where(mask, a)


def readout_of_mjdata(scene: Scene, d: mujoco.MjData) -> Readout:
    """A ``Readout`` (NumPy float32) of one MuJoCo C ``MjData``."""
    walls = contacts.WallRange.of(scene.wall_geoms)
    force, max_force, count = contacts.wall_contacts_c(d, walls)
    g = scene.catheter_geoms
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return Readout(
        qpos=f32(d.qpos),
        qvel=f32(d.qvel),
        head=f32(d.site_xpos[scene.head_site]),
        cath_pos=f32(d.geom_xpos[g]),
        cath_axis=f32(d.geom_xmat[g].reshape(-1, 3, 3)[:, :, 2]),
        wall_force=f32(force),
        max_contact_force=f32(max_force),
        num_contacts=f32(count),
        overflow=f32(0.0),
        force_proxy=f32(np.linalg.norm(d.qfrc_constraint[:3])),
        finite=np.asarray(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))),
    )


def default_impl() -> str:
    """``"warp"`` on a GPU, MuJoCo C (``"c"``) elsewhere."""
    return "warp" if jax.default_backend() == "gpu" else "c"


def make_backend(
    scene: Scene,
    impl: str | None,
    num_envs: int = 1,
    num_threads: int | None = None,
    pool: PhantomPool | None = None,
):
    """The physics backend for ``impl`` (None: ``default_impl()``); ``pool``: step envs in its phantoms
    (``scene`` is then ``pool.scene``)."""
    impl = default_impl() if impl is None else impl
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS} (or None to choose), got {impl!r}")
    if impl == "c":
        from mjxcath.sim.mujoco_c import CBackend

        return CBackend(scene, num_threads=num_threads, pool=pool)
    return MJXBackend(scene, impl, num_envs, pool=pool)
