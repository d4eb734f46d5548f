"""Catheter navigation: push/pull and rotate a passive catheter until its head reaches a target.

| item | value |
|---|---|
| action | ``[push/pull, rotate]`` in [-1, 1]^2 (clipped): slider velocity command and rotator torque command, the same on every physics substep |
| observation | ``"state"``: slider/rotator/hinge positions and velocities, head position, target position (float32 vector); ``"pixels"``: top-view uint8 image (H, W, frame_stack); ``"both"``: dict of the two |
| reward | eq. (1) of the paper: +10 if d(head, target) <= delta, else -d (metres) |
| termination | success (d <= delta), or a diverged simulation (non-finite state; the env is reset and counted) |
| truncation | ``max_episode_steps`` control steps (kept apart from termination in ``info["truncation"]``) |
| reset | catheter straight, slider at 0, insertion point displaced uniformly inside a ball of radius ``insertion_noise`` (from the PRNG key) |

Per-step metrics: ``distance``, ``success``, ``wall_force`` (sum of the normal forces of catheter-wall contacts, N,
from the constraint forces), ``max_contact_force`` (largest single catheter-wall contact force), ``force_proxy``
(CathSim's proxy: norm of the constraint force on the first three DOFs), ``num_contacts`` (active catheter-wall
contacts), ``contact_overflow`` (1 if the contact or constraint capacity overflowed: contacts were dropped),
``head_outside_lumen`` (1 if the head is outside every lumen centerline tube of the phantom: it went through a
wall or out of an open vessel end), ``nan_actions`` (1 if the action had non-finite entries, replaced by 0), ``diverged`` (1 if the physics state became
non-finite and the env was reset), ``reward/distance``, ``reward/success``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mjxcath.envs.base import Env, State
from mjxcath.sim.catheter import CATHETER_PRESETS, CatheterConfig
from mjxcath.sim.phantoms import Phantom, get_phantom
from mjxcath.sim.physics import PhysicsConfig, check_backend, get_physics
from mjxcath.sim.scene import Scene, build_scene

ObsType = Literal["state", "pixels", "both"]

_CONTACT_ROWS = (
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS),
    int(mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL),
)


@dataclasses.dataclass(frozen=True)
class NavConfig:
    """Configuration of the navigation task (saved with every checkpoint)."""

    phantom: str = "tube"
    """Registered phantom name (``mjxcath.sim.phantoms.list_phantoms()``)."""
    target: str | None = None
    """Target site name; None: the phantom's first target (``bca`` for the arches)."""
    catheter: str = "cathsim"
    """Catheter preset: ``cathsim`` (CathSim 2024 guidewire, 84 links) or ``tiny`` (8 links, tests)."""
    physics: str = "cathsim"
    """Physics preset (``mjxcath.sim.physics.PHYSICS_PRESETS``)."""
    sim: str | None = None
    """Simulation preset (``mjxcath.sim.presets.SIM_PRESETS``, e.g. ``exact`` or the training default ``nofluid_stiff``): sets catheter and
    physics together and overrides ``catheter``/``physics``. See docs/FIDELITY.md."""
    impl: str | None = None
    """MJX implementation: ``"warp"``, ``"jax"``, or None to choose (warp on GPU; on CPU jax when it supports the
    preset and phantom, else warp)."""
    num_envs: int = 1
    """How many envs will be vmapped together; sizes MJX-warp's contact pool (summed over envs)."""
    naconmax_per_env: int | None = None
    """MJX-warp contact capacity per env; None: the physics preset's."""
    njmax: int | None = None
    """MJX-warp constraint rows per env; None: the physics preset's. Overflow drops contacts (counted in
    ``metrics["contact_overflow"]``): raise it if that metric is ever nonzero."""
    delta: float = 0.008
    """Success radius (m): paper 8 mm."""
    max_episode_steps: int = 2000
    """Truncation length in control steps (paper: 2000)."""
    insertion_noise: float = 0.001
    """Radius of the ball in which the insertion point is displaced at reset (m)."""
    obs_type: ObsType = "state"
    """Observation: state vector, top-view pixels, or both."""
    image_size: int = 128
    """Side of the square top-view image (pixels)."""
    frame_stack: int = 1
    """Number of most recent frames stacked in pixel observations."""
    draw_target: bool = False
    """Draw the target marker into pixel observations."""

    def __post_init__(self) -> None:
        if self.delta <= 0:
            raise ValueError(f"NavConfig.delta must be > 0 (metres), got {self.delta}")
        if self.max_episode_steps < 1:
            raise ValueError(f"NavConfig.max_episode_steps must be >= 1, got {self.max_episode_steps}")
        if self.obs_type not in ("state", "pixels", "both"):
            raise ValueError(f"NavConfig.obs_type must be 'state', 'pixels' or 'both', got {self.obs_type!r}")
        if self.num_envs < 1 or self.frame_stack < 1 or self.image_size < 8:
            raise ValueError("NavConfig needs num_envs >= 1, frame_stack >= 1 and image_size >= 8")
        if self.catheter not in CATHETER_PRESETS:
            raise ValueError(
                f"unknown catheter preset {self.catheter!r}; presets: {sorted(CATHETER_PRESETS)}"
            )


# impl="jax" has no broadphase: it compiles every catheter-link x wall-geom pair; beyond this many pairs (or a long
# chain, whose XLA-CPU compile grows fast) MuJoCo Warp is the better CPU backend too.
JAX_MAX_PAIRS = 20_000
JAX_MAX_LINKS = 32


def choose_impl(physics: PhysicsConfig, phantom: Phantom, catheter: CatheterConfig | None = None) -> str:
    """Default MJX implementation for this machine, preset, phantom and catheter."""
    if jax.default_backend() == "gpu":
        return "warp"
    if catheter is not None and (
        catheter.total_links > JAX_MAX_LINKS or catheter.total_links * phantom.num_wall_geoms > JAX_MAX_PAIRS
    ):
        return "warp"
    try:
        check_backend(
            physics, "jax", has_mesh_walls=bool(phantom.meshes), requires_impl=phantom.requires_impl
        )
    except ValueError:
        return "warp"
    return "jax"


class CatheterNavigation(Env):
    """Navigate the catheter head to a target in a vessel phantom (see the module docstring)."""

    def __init__(
        self,
        config: NavConfig = NavConfig(),
        *,
        catheter: CatheterConfig | None = None,
        phantom: Phantom | None = None,
        physics: PhysicsConfig | None = None,
    ) -> None:
        """Build the scene and precompute every id; ``catheter``/``phantom``/``physics`` override the presets."""
        self.config = config
        if config.sim is not None:
            from mjxcath.sim.presets import get_sim_preset

            sim_cath, sim_phys = get_sim_preset(config.sim)
        else:
            sim_cath, sim_phys = CATHETER_PRESETS[config.catheter](), get_physics(config.physics)
        cath = catheter if catheter is not None else sim_cath
        phan = phantom if phantom is not None else get_phantom(config.phantom)
        phys = physics if physics is not None else sim_phys
        capacity = {
            k: getattr(config, k) for k in ("naconmax_per_env", "njmax") if getattr(config, k) is not None
        }
        if capacity:
            phys = dataclasses.replace(phys, **capacity)
        self.impl = config.impl if config.impl is not None else choose_impl(phys, phan, cath)
        check_backend(phys, self.impl, has_mesh_walls=bool(phan.meshes), requires_impl=phan.requires_impl)
        self.target_name = config.target if config.target is not None else next(iter(phan.targets))
        phan.target(self.target_name)  # clear error for an unknown target
        self.scene: Scene = build_scene(cath, phan, phys)
        m = self.scene.model
        self.mj_model = m
        self.mjx_model = mjx.put_model(m, impl=self.impl)
        kwargs: dict[str, Any] = {}
        if self.impl == "warp":
            kwargs = dict(naconmax=phys.naconmax_per_env * config.num_envs, njmax=phys.njmax)
        self._data0 = mjx.make_data(m, impl=self.impl, **kwargs)
        self._target = jnp.asarray(m.site_pos[self.scene.target_sites[self.target_name]], jnp.float32)
        self._mount_body = m.body_mocapid.tolist().index(self.scene.mount_mocap)
        self._mount0 = jnp.asarray(m.body_pos[self._mount_body])
        self._wall_lo = int(self.scene.wall_geoms[0]) if len(self.scene.wall_geoms) else -1
        self._wall_hi = int(self.scene.wall_geoms[-1]) + 1 if len(self.scene.wall_geoms) else -1
        # lumen centerlines (all branches) for the outside-lumen check: segments (S, 2, 3) and radii (S,)
        segs, rads = [], []
        for cl in (phan.lumen or phan.centerlines).values():
            cl = np.asarray(cl, float)
            segs.append(np.stack([cl[:-1, :3], cl[1:, :3]], axis=1))
            rads.append(0.5 * (cl[:-1, 3] + cl[1:, 3]))
        self._lumen_segments = jnp.asarray(np.concatenate(segs), jnp.float32) if segs else None
        self._lumen_radii = jnp.asarray(np.concatenate(rads), jnp.float32) if rads else None
        self._renderer = None
        if config.obs_type in ("pixels", "both"):
            from mjxcath.render import TopViewRenderer  # optional heavy dependency of pixel obs

            self._renderer = TopViewRenderer(
                m,
                phan,
                width=config.image_size,
                height=config.image_size,
                catheter_geoms=self.scene.catheter_geoms,
            )

    # ------------------------------------------------------------------ contract
    @property
    def action_size(self) -> int:
        """Two actions: push/pull and rotate."""
        return 2

    @property
    def dt(self) -> float:
        """Control step (s): physics timestep x substeps."""
        return self.scene.physics.control_dt

    @property
    def state_obs_size(self) -> int:
        """Length of the state observation vector."""
        return 2 * self.mj_model.nq + 6

    @property
    def observation_shape(self) -> Any:
        """Shape of one observation."""
        img = (self.config.image_size, self.config.image_size, self.config.frame_stack)
        return {
            "state": (self.state_obs_size,),
            "pixels": img,
            "both": {"pixels": img, "state": (self.state_obs_size,)},
        }[self.config.obs_type]

    @property
    def target_pos(self) -> jax.Array:
        """Position of the target (3,)."""
        return self._target

    def reset(self, rng: jax.Array) -> State:
        """Straight catheter, slider at 0, insertion point displaced uniformly in a ball (deterministic per key)."""
        rng, k_dir, k_rad = jax.random.split(rng, 3)
        d = self._reset_data(k_dir, k_rad)
        zero = jnp.zeros((), jnp.float32)
        metrics = self._metrics(d, nan_actions=zero, diverged=zero, reward_success=zero)
        metrics["reward/distance"] = zero
        obs, render_state = self._observe(d, None)
        info = {
            "rng": rng,
            "steps": jnp.zeros((), jnp.int32),
            "truncation": zero,
            "terminated": zero,
            "final_obs": obs,
            "final_head": d.site_xpos[self.scene.head_site].astype(jnp.float32),
        }
        if render_state is not None:
            info["render_state"] = render_state
            info["final_render_state"] = render_state
        return State(data=d, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (``substeps`` physics steps with the same control), then auto-reset if done."""
        action = self._check_action(action)
        finite = jnp.all(jnp.isfinite(action))
        action = jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)
        d = state.data.replace(ctrl=action.astype(state.data.ctrl.dtype))

        mx = self._model_for(d)

        def substep(d, _):
            return mjx.step(mx, d), None

        d, _ = jax.lax.scan(substep, d, None, length=self.scene.physics.substeps)

        diverged = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))
        head = d.site_xpos[self.scene.head_site]
        dist = jnp.linalg.norm(head - self._target)
        success = (dist <= self.config.delta) & ~diverged
        prev_dist = state.metrics["distance"]
        reward = jnp.where(success, 10.0, -jnp.where(diverged, prev_dist, dist)).astype(jnp.float32)
        steps = state.info["steps"] + 1
        terminated = success | diverged
        truncated = (steps >= self.config.max_episode_steps) & ~terminated
        done = terminated | truncated

        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        metrics = self._metrics(
            d, nan_actions=f32(~finite), diverged=f32(diverged), reward_success=f32(success)
        )
        metrics["reward/distance"] = jnp.where(success, 0.0, reward).astype(jnp.float32)
        obs, render_state = self._observe(d, state.info.get("render_state"))
        # a diverged state must not leak into observations: keep the last finite ones
        obs = jax.tree.map(lambda new, old: jnp.where(diverged, old, new), obs, state.obs)

        rng, k_reset = jax.random.split(state.info["rng"])
        reset_data, reset_obs, reset_render_state = self._autoreset_candidate(k_reset)
        data = d.where(done, reset_data)
        next_obs = jax.tree.map(lambda r, o: jnp.where(done, r, o), reset_obs, obs)
        info = {
            "rng": rng,
            "steps": jnp.where(done, 0, steps).astype(jnp.int32),
            "truncation": f32(truncated),
            "terminated": f32(terminated),
            "final_obs": obs,
            # head after this step, before any auto-reset (the last finite one if the step diverged)
            "final_head": jnp.where(diverged, state.info["final_head"], head).astype(jnp.float32),
        }
        if render_state is not None:
            render_state = jnp.where(diverged, state.info["render_state"], render_state)
            info["render_state"] = jnp.where(done, reset_render_state, render_state)
            info["final_render_state"] = render_state
        return State(data=data, obs=next_obs, reward=reward, done=f32(done), metrics=metrics, info=info)

    # ------------------------------------------------------------------ pieces
    def _check_action(self, action: Any) -> jax.Array:
        shape = jnp.shape(action)
        if shape != (self.action_size,):
            raise ValueError(
                f"action must have shape ({self.action_size},) per env ([push/pull, rotate] in [-1, 1]); got "
                f"{shape}. For a batch, vmap step over the leading axis."
            )
        action = jnp.asarray(action)
        if not jnp.issubdtype(action.dtype, jnp.floating):
            raise TypeError(
                f"action must be a floating-point array of shape ({self.action_size},); got {action.dtype}"
            )
        return action

    def _insertion_offset(self, k_dir: jax.Array, k_rad: jax.Array) -> jax.Array:
        """Displacement of the insertion point: uniform in a ball of radius ``insertion_noise``."""
        direction = jax.random.normal(k_dir, (3,))
        direction = direction / jnp.maximum(jnp.linalg.norm(direction), 1e-12)
        return self.config.insertion_noise * jax.random.uniform(k_rad) ** (1.0 / 3.0) * direction

    def _raw_reset_data(self, offset: jax.Array):
        """Initial physics state with the mount displaced by ``offset``, before any kinematics."""
        mocap_pos = self._data0.mocap_pos.at[self.scene.mount_mocap].set(self._mount0 + offset)
        return self._data0.replace(mocap_pos=mocap_pos.astype(self._data0.mocap_pos.dtype))

    def _reset_data(self, k_dir: jax.Array, k_rad: jax.Array):
        d = self._raw_reset_data(self._insertion_offset(k_dir, k_rad))
        return mjx.forward(self._model_for(d), d)

    def _autoreset_candidate(self, key: jax.Array):
        """(data, obs, render state) of a new episode for auto-reset, without a per-env ``mjx.forward``.

        A reset catheter is the straight initial wire translated rigidly by the insertion offset, so its geom and
        site positions are the (unbatched, computed once per batch) initial kinematics plus the offset. The data
        carries no kinematics: the next ``mjx.step`` recomputes them from qpos and mocap_pos. Same keys as
        ``reset(key)``, and the same observation up to float rounding (tested).
        """
        _, k_dir, k_rad = jax.random.split(key, 3)
        offset = self._insertion_offset(k_dir, k_rad)
        d0 = self._raw_reset_data(jnp.zeros(3))
        view = mjx.forward(self._model_for(d0), d0)  # depends on no batched input: computed once under vmap
        cath = jnp.zeros(self.mj_model.ngeom, bool).at[self.scene.catheter_geoms].set(True)
        geom_xpos = jnp.where(cath[:, None], view.geom_xpos + offset, view.geom_xpos)
        site_xpos = view.site_xpos.at[self.scene.head_site].add(offset)
        view = view.replace(
            geom_xpos=geom_xpos.astype(view.geom_xpos.dtype), site_xpos=site_xpos.astype(view.site_xpos.dtype)
        )
        obs, render_state = self._observe(view, None)
        return self._raw_reset_data(offset), obs, render_state

    def _model_for(self, d):
        """The MJX model for this env's insertion point.

        MuJoCo C and MJX-warp move the children of a mocap body with ``mocap_pos``; MJX ``impl="jax"`` only moves
        the mocap body itself, so there the mount's ``body_pos`` model field is set per env (a batched model leaf
        under vmap).
        """
        if self.impl != "jax":
            return self.mjx_model
        pos = d.mocap_pos[self.scene.mount_mocap].astype(self.mjx_model.body_pos.dtype)
        return self.mjx_model.replace(body_pos=self.mjx_model.body_pos.at[self._mount_body].set(pos))

    def state_observation(self, d) -> jax.Array:
        """State vector: qpos, qvel, head position, target position (float32)."""
        head = d.site_xpos[self.scene.head_site]
        return jnp.concatenate([d.qpos, d.qvel, head, self._target]).astype(jnp.float32)

    def _observe(self, d, prev_render_state):
        """Observation and (for pixels) the compact render state (frame_stack, n_caps, 6) float16."""
        if self._renderer is None:
            return self.state_observation(d), None
        frame = self._renderer.render_state(d.geom_xpos, d.geom_xmat)
        k = self.config.frame_stack
        if prev_render_state is None:
            render_state = jnp.repeat(frame[None], k, axis=0)
        else:
            render_state = jnp.concatenate([prev_render_state[1:], frame[None]], axis=0)
        pixels = self.render_from_state(render_state)
        if self.config.obs_type == "pixels":
            return pixels, render_state
        return {"pixels": pixels, "state": self.state_observation(d)}, render_state

    def render_from_state(self, render_state: jax.Array) -> jax.Array:
        """uint8 (H, W, frame_stack) image from a compact render state (frame_stack, n_caps, 6)."""
        if self._renderer is None:
            raise ValueError("render_from_state needs a pixel observation env (obs_type 'pixels' or 'both')")
        target = self._target if self.config.draw_target else None
        frames = jax.vmap(lambda s: self._renderer.draw(s, target_pos=target))(render_state)
        return jnp.moveaxis(frames, 0, -1)

    def _metrics(self, d, *, nan_actions, diverged, reward_success) -> dict[str, jax.Array]:
        head = d.site_xpos[self.scene.head_site]
        dist = jnp.linalg.norm(head - self._target)
        wall_force, max_force, n_contacts, overflow = self._contact_forces(d)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        bad = ~jnp.isfinite(dist)
        return {
            "distance": f32(jnp.where(bad, 0.0, dist)),
            "success": f32((dist <= self.config.delta) & ~bad),
            "wall_force": f32(jnp.nan_to_num(wall_force)),
            "max_contact_force": f32(jnp.nan_to_num(max_force)),
            "force_proxy": f32(jnp.nan_to_num(jnp.linalg.norm(d.qfrc_constraint[:3]))),
            "num_contacts": f32(n_contacts),
            "head_outside_lumen": f32(self.outside_lumen(head) & ~bad),
            "contact_overflow": f32(overflow),
            "nan_actions": nan_actions,
            "diverged": diverged,
            "reward/success": 10.0 * reward_success,
        }

    def outside_lumen(self, point: jax.Array) -> jax.Array:
        """Whether ``point`` (3,) is farther from every lumen centerline segment than that segment's radius.

        The phantom's lumen segments (or, if it has none, its centerlines) define the lumen; a head outside it
        means the wire went through a wall or out of an open vessel end. False when the phantom has neither.
        """
        if self._lumen_segments is None:
            return jnp.zeros((), bool)
        a, b = self._lumen_segments[:, 0], self._lumen_segments[:, 1]
        ab = b - a
        t = jnp.clip(
            jnp.sum((point - a) * ab, axis=1) / jnp.maximum(jnp.sum(ab * ab, axis=1), 1e-18), 0.0, 1.0
        )
        dist = jnp.linalg.norm(point - (a + t[:, None] * ab), axis=1)
        return jnp.all(dist > self._lumen_radii)

    def _is_wall(self, geom: jax.Array) -> jax.Array:
        return (geom >= self._wall_lo) & (geom < self._wall_hi)

    def _contact_forces(self, d):
        """(sum of wall normal forces, max single wall contact force, active wall contacts, overflow flag)."""
        impl = d._impl
        if self.impl == "warp":
            njmax = impl.efc__force.shape[0]
            rows = jnp.arange(njmax)
            cid = impl.efc__id
            geom = impl.contact__geom[jnp.clip(cid, 0, impl.contact__geom.shape[0] - 1)]
            is_contact = jnp.isin(impl.efc__type, jnp.array(_CONTACT_ROWS))
            wall = (rows < impl.nefc) & is_contact & (self._is_wall(geom[:, 0]) | self._is_wall(geom[:, 1]))
            force = jnp.where(wall, impl.efc__force, 0.0)
            # rows of one contact are consecutive: group them by changes of the contact id
            first = jnp.concatenate([jnp.ones(1, bool), cid[1:] != cid[:-1]]) & wall
            group = jnp.cumsum(first) - 1
            per_contact = jax.ops.segment_sum(force, jnp.where(wall, group, njmax), num_segments=njmax + 1)[
                :-1
            ]
            # a full constraint table means rows were (or may have been) dropped
            overflow = (impl.overflow != 0) | (impl.nefc >= njmax)
            return force.sum(), per_contact.max(), first.sum(), overflow
        con = impl.contact
        rows_per = jnp.where(con.dim > 1, 2 * (con.dim - 1), 1)
        active = con.dist < con.includemargin
        wall = active & (self._is_wall(con.geom[:, 0]) | self._is_wall(con.geom[:, 1]))
        efc_force = impl.efc_force
        offs = jnp.arange(max(1, 2 * (self.scene.physics.condim - 1)))
        idx = con.efc_address[:, None] + offs[None, :]
        valid = (offs[None, :] < rows_per[:, None]) & (con.efc_address[:, None] >= 0)
        per_contact = jnp.where(valid, efc_force[jnp.clip(idx, 0, efc_force.shape[0] - 1)], 0.0).sum(axis=1)
        per_contact = jnp.where(wall, per_contact, 0.0)
        max_force = per_contact.max() if per_contact.size else jnp.zeros(())
        return per_contact.sum(), max_force, wall.sum(), jnp.zeros((), bool)


def make(name: str = "navigate", **overrides: Any) -> CatheterNavigation:
    """Build a registered env: ``make("navigate", phantom="arch1", target="bca", obs_type="pixels", ...)``."""
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; registered envs: {sorted(ENVS)}")
    return ENVS[name](**overrides)


def _navigate(**overrides: Any) -> CatheterNavigation:
    env_fields = {f.name for f in dataclasses.fields(NavConfig)}
    unknown = set(overrides) - env_fields - {"catheter_config", "phantom_obj", "physics_config"}
    if unknown:
        raise TypeError(f"unknown NavConfig fields {sorted(unknown)}; valid: {sorted(env_fields)}")
    cfg = NavConfig(**{k: v for k, v in overrides.items() if k in env_fields})
    return CatheterNavigation(
        cfg,
        catheter=overrides.get("catheter_config"),
        phantom=overrides.get("phantom_obj"),
        physics=overrides.get("physics_config"),
    )


ENVS = {"navigate": _navigate}
