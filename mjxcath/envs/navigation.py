"""Catheter navigation: push/pull and rotate a passive catheter until its head reaches a target.

| item | value |
|---|---|
| action | ``[push/pull, rotate]`` in [-1, 1]^2 (clipped): slider velocity command and rotator torque command, the same on every physics substep |
| observation | ``"state"``: slider/rotator/hinge positions and velocities, head position, target position (float32 vector); ``"pixels"``: top-view uint8 image (H, W, frame_stack); ``"both"``: dict of the two |
| reward | eq. (1) of the paper: +10 if d(head, target) <= delta, else -d (metres); optional geodesic shaping (``shaping``) and wall-force cost (``force_penalty``) |
| termination | success (d <= delta), a diverged simulation (non-finite state; the env is reset and counted) with ``divergence="terminate"``, or, in a training env with ``lumen_exit_penalty``, a head outside the lumen |
| truncation | ``max_episode_steps`` control steps (kept apart from termination in ``info["truncation"]``) |
| reset | catheter straight, slider at 0, insertion point displaced uniformly inside a ball of radius ``insertion_noise`` (from the PRNG key) |
| phantom pool | ``arch_pool`` / ``arch_pool_extra``: every reset draws one of several arches (``info["arch"]``, ``metrics["arch"]``); the state observation's target, the reward, the lumen test, the shaping path and the image background are that arch's |

Physics backends (``impl``, ``mjxcath.sim.backends``): MuJoCo C over the whole batch through one host callback
(``"c"``, the default on a CPU), MuJoCo Warp (``"warp"``, the default on a GPU) or MJX's JAX pipeline (``"jax"``);
the env reads every backend through the same ``Readout``.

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

from mjxcath.envs.base import Env, State
from mjxcath.envs.geodesic import GeodesicPath, GeodesicPaths
from mjxcath.sim.backends import Readout, make_backend
from mjxcath.sim.catheter import CatheterConfig
from mjxcath.sim.phantoms import Phantom, get_phantom
from mjxcath.sim.physics import IMPLS, PhysicsConfig
from mjxcath.sim.pool import POOL_VIEW, PhantomPool, build_pool, sample_arches
from mjxcath.sim.presets import TRAINING_DEFAULT, get_sim_preset
from mjxcath.sim.scene import Scene, build_scene

ObsType = Literal["state", "pixels", "both"]


@dataclasses.dataclass(frozen=True)
class NavConfig:
    """Configuration of the navigation task (saved with every run). The defaults are the training defaults."""

    phantom: str = "arch1"
    """Registered phantom name (``mjxcath.sim.phantoms.list_phantoms()``), or a CathSim phantom file
    ``PATH/phantomN.xml`` (its ``meshes/`` folder beside it)."""
    target: str | None = None
    """Target site name; None: the phantom's first target (``bca`` for the arches)."""
    sim: str = TRAINING_DEFAULT
    """Simulation preset (``mjxcath.sim.presets.SIM_PRESETS``): the catheter and the physics options together.
    ``nofluid_stiff`` (training default), ``exact`` (CathSim 2024), ``tiny`` (8-link wire for tests); see
    docs/FIDELITY.md. Custom catheters or physics: pass ``catheter=`` / ``physics=`` objects to the env."""
    impl: str | None = None
    """Physics backend: ``"c"`` (MuJoCo C on all host cores), ``"warp"`` (MuJoCo Warp), ``"jax"`` (MJX), or
    None: warp on a GPU, C otherwise."""
    num_envs: int = 1
    """How many envs will be vmapped together; sizes MJX-warp's contact pool (summed over envs)."""
    num_threads: int | None = None
    """Host threads of the MuJoCo C backend; None: every core this process may use."""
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
    obs_type: ObsType = "pixels"
    """Observation: state vector, top-view pixels (the paper's), or both."""
    image_size: int = 128
    """Side of the square top-view image (pixels)."""
    frame_stack: int = 1
    """Number of most recent frames stacked in pixel observations."""
    draw_target: bool = False
    """Draw the target marker into pixel observations."""
    min_wire_px: float = 1.0
    """Draw the wire at least this many pixels wide (0: its physical width, ~0.7 px at 128x128 on the arches,
    which antialiasing turns into a faint line)."""
    proprio: bool = True
    """Add proprioception to pixel observations (``obs["proprio"]``: slider position, cos/sin of the rotation,
    the last action): what the surgeon's hands know."""
    initial_rotation: float = float(np.pi)
    """Half-range (rad) of the uniform random rotation of the wire at reset: the plane the pre-curved tip
    bends in (pi: any direction; a held full push with full rotation still reaches arch1's BCA in most episodes,
    docs/RESULTS.md). 0: the tip always starts in the same plane (the paper's reset)."""
    train_episode_steps: int | None = 300
    """Episode cap of a training env (``CatheterNavigation(..., training=True)``); None: ``max_episode_steps``.
    Evaluation envs always use ``max_episode_steps``."""
    stagger_starts: bool = True
    """Training envs start their first episode at a random step counter in ``[0, cap)``, so episodes end (and
    reset) all through training instead of all at once."""
    divergence: Literal["truncate", "terminate"] = "truncate"
    """How a diverged simulation ends its episode: as a time-out (the learner bootstraps from the last finite
    observation) or as a termination (no bootstrap)."""
    lumen_exit_penalty: float | None = None
    """Training envs only: a head that leaves the lumen (``metrics["head_outside_lumen"]``: through a wall or out
    of an open vessel end) ends its episode as a termination (no bootstrap) with this penalty subtracted from the
    reward, e.g. 10 (the size of eq. (1)'s success bonus). None: nothing stops a head outside the lumen (the
    paper's env). Evaluation envs never end an episode for it: they report it."""
    force_penalty: float = 0.0
    """Coefficient c (1/N) of a wall-force cost in the reward: ``-c * metrics["wall_force"]`` every step (the sum
    of the catheter-wall normal forces, N), reported as ``metrics["reward/force"]``. 0: the paper's reward. Eq. (1)
    is always reported as ``metrics["reward/eq1"]``."""
    shaping: float = 10.0
    """Coefficient k (1/m) of potential-based shaping added to the TRAINING reward: ``k (gamma phi(s') -
    phi(s))`` with ``phi = -`` the geodesic distance of the head to the target along the target's centerline. 0:
    the paper's reward, eq. (1). Eq. (1) is always reported as ``metrics["reward/eq1"]``."""
    shaping_gamma: float = 0.99
    """The gamma of the shaping term (the learner's discount keeps it policy-invariant)."""
    arch_pool: int = 0
    """> 0: instead of ``phantom``, a pool of this many procedural arches (``mjxcath.sim.pool.sample_arches``:
    types ``arch_pool_types``, drawn from ``arch_pool_seed``), one of them drawn at random at every reset; the
    top camera frames ``mjxcath.sim.pool.POOL_VIEW``, a box holding every arch the sampler draws. 0: ``phantom``
    alone (unless ``arch_pool_extra`` names some)."""
    arch_pool_seed: int = 0
    """Seed of the pool's arches: another seed gives held-out arches."""
    arch_pool_types: tuple[int, ...] = (1, 2)
    """Arch types (1, 2, 3) the pool's arches are drawn from."""
    arch_pool_extra: tuple[str, ...] = ()
    """Registered arches added to the pool after the sampled ones, e.g. ``arch1 arch2``: those arches under the
    pool's camera (with ``arch_pool=0``: a pool of these alone)."""
    pool_view: str | None = None
    """The camera of a pool: None frames ``POOL_VIEW``; a registered phantom's name frames that phantom as its
    own env does (a policy trained on ``arch1`` sees a pool at the scale it was trained at)."""

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(f"NavConfig.{msg}")

        need(self.delta > 0, f"delta must be > 0 (metres), got {self.delta}")
        need(self.max_episode_steps >= 1, f"max_episode_steps must be >= 1, got {self.max_episode_steps}")
        need(self.insertion_noise >= 0, f"insertion_noise must be >= 0 (metres), got {self.insertion_noise}")
        need(
            self.obs_type in ("state", "pixels", "both"),
            f"obs_type must be 'state', 'pixels' or 'both', got {self.obs_type!r}",
        )
        need(
            self.impl is None or self.impl in IMPLS, f"impl must be one of {IMPLS} or None, got {self.impl!r}"
        )
        need(self.num_envs >= 1, f"num_envs must be >= 1, got {self.num_envs}")
        need(self.frame_stack >= 1, f"frame_stack must be >= 1, got {self.frame_stack}")
        need(self.image_size >= 8, f"image_size must be >= 8, got {self.image_size}")
        need(
            self.num_threads is None or self.num_threads >= 1,
            f"num_threads must be >= 1, got {self.num_threads}",
        )
        need(self.min_wire_px >= 0, f"min_wire_px must be >= 0, got {self.min_wire_px}")
        need(self.initial_rotation >= 0, f"initial_rotation must be >= 0 (rad), got {self.initial_rotation}")
        need(self.force_penalty >= 0, f"force_penalty must be >= 0 (1/N), got {self.force_penalty}")
        need(
            self.lumen_exit_penalty is None or self.lumen_exit_penalty >= 0,
            f"lumen_exit_penalty must be >= 0 (subtracted from the reward) or None (off), got {self.lumen_exit_penalty}",
        )
        need(
            self.train_episode_steps is None or self.train_episode_steps >= 1,
            f"train_episode_steps must be >= 1 or None, got {self.train_episode_steps}",
        )
        need(
            self.divergence in ("truncate", "terminate"),
            f"divergence must be 'truncate' or 'terminate', got {self.divergence!r}",
        )
        need(self.shaping >= 0, f"shaping must be >= 0 (1/m), got {self.shaping}")
        need(0 < self.shaping_gamma <= 1, f"shaping_gamma must be in (0, 1], got {self.shaping_gamma}")
        need(
            self.arch_pool >= 0,
            f"arch_pool must be >= 0 (arches in the pool; 0: no pool), got {self.arch_pool}",
        )
        need(
            len(self.arch_pool_types) > 0 and set(self.arch_pool_types) <= {1, 2, 3},
            f"arch_pool_types must be a non-empty subset of (1, 2, 3), got {self.arch_pool_types}",
        )
        need(
            self.pool_view is None or self.pooled,
            f"pool_view applies to a phantom pool (arch_pool > 0 or arch_pool_extra); got {self.pool_view!r}",
        )

    @property
    def pooled(self) -> bool:
        """Whether this env draws its phantom from a pool."""
        return self.arch_pool > 0 or len(self.arch_pool_extra) > 0


def pool_phantoms(config: NavConfig) -> list[Phantom]:
    """The phantoms of ``config``'s pool: ``arch_pool`` sampled arches, then the ``arch_pool_extra`` ones."""
    sampled = (
        sample_arches(config.arch_pool, config.arch_pool_seed, config.arch_pool_types)
        if config.arch_pool
        else []
    )
    return sampled + [get_phantom(name) for name in config.arch_pool_extra]


def pool_view(name: str | None) -> tuple[np.ndarray, np.ndarray]:
    """The box a pool's camera frames: ``POOL_VIEW`` (None), or the visual extent of the phantom ``name``."""
    if name is None:
        return POOL_VIEW
    phantom = get_phantom(name)
    if phantom.camera_pos is not None:
        raise ValueError(f"pool_view {name!r}: a phantom with its own camera_pos cannot frame a pool")
    v = phantom.visual_vertices
    return v.min(axis=0), v.max(axis=0)


def lumen_segments(phantom: Phantom) -> tuple[np.ndarray, np.ndarray] | None:
    """The phantom's lumen (or, without one, centerline) segments (S, 2, 3) and radii (S,); None without
    either."""
    segs, rads = [], []
    for cl in (phantom.lumen or phantom.centerlines).values():
        cl = np.asarray(cl, float)
        segs.append(np.stack([cl[:-1, :3], cl[1:, :3]], axis=1))
        rads.append(0.5 * (cl[:-1, 3] + cl[1:, 3]))
    return (np.concatenate(segs), np.concatenate(rads)) if segs else None


class CatheterNavigation(Env):
    """Navigate the catheter head to a target in a vessel phantom (see the module docstring)."""

    def __init__(
        self,
        config: NavConfig = NavConfig(),
        *,
        catheter: CatheterConfig | None = None,
        phantom: Phantom | None = None,
        physics: PhysicsConfig | None = None,
        training: bool = False,
        auto_reset: bool = True,
    ) -> None:
        """Build the scene and the physics backend; ``catheter``/``phantom``/``physics`` override the presets.
        ``training``: a training env (episode cap ``train_episode_steps``, staggered starts if configured).
        ``auto_reset=False``: ``step`` never resets and applies no episode cap (``done`` = the target reached or
        a diverged simulation): for wrappers that count episodes and reset themselves (MuJoCo Playground's,
        ``mjxcath.adapters.playground``)."""
        self.config = config
        self.training = training
        self.auto_reset = auto_reset
        self.episode_steps = (
            config.train_episode_steps
            if training and config.train_episode_steps
            else config.max_episode_steps
        )
        sim_cath, sim_phys = get_sim_preset(config.sim)
        cath = catheter if catheter is not None else sim_cath
        phys = physics if physics is not None else sim_phys
        capacity = {
            k: getattr(config, k) for k in ("naconmax_per_env", "njmax") if getattr(config, k) is not None
        }
        if capacity:
            phys = dataclasses.replace(phys, **capacity)
        self.pool: PhantomPool | None = None
        if config.pooled:
            if phantom is not None:
                raise ValueError(
                    "a phantom pool (arch_pool, arch_pool_extra) draws its own phantoms: pass no phantom"
                )
            self.pool = build_pool(cath, pool_phantoms(config), phys, pool_view(config.pool_view))
            phan = self.pool.scene.phantom
        else:
            phan = phantom if phantom is not None else get_phantom(config.phantom)
        self.target_name = config.target if config.target is not None else next(iter(phan.targets))
        phan.target(self.target_name)  # clear error for an unknown target
        self.scene: Scene = self.pool.scene if self.pool is not None else build_scene(cath, phan, phys)
        m = self.scene.model
        self.mj_model = m
        self.physics = make_backend(
            self.scene, config.impl, config.num_envs, config.num_threads, pool=self.pool
        )
        self.impl: str = self.physics.impl
        self._initial = jax.tree.map(jnp.asarray, self.physics.initial_readout())
        self._mocap0 = jnp.asarray(
            mujoco.MjData(m).mocap_pos, jnp.float32
        )  # the model's mocap body positions
        scenes = self.pool.scenes if self.pool is not None else (self.scene,)
        # per phantom (one without a pool): target (K, 3), lumen segments (K, S, 2, 3) and radii (K, S) for the
        # outside-lumen check (padding: far segments of radius -1, which never hold a point), target centerline
        self._targets = jnp.asarray(
            np.stack([sc.model.site_pos[sc.target_sites[self.target_name]] for sc in scenes]), jnp.float32
        )
        self._target = self._targets[0]
        lumens = [lumen_segments(sc.phantom) for sc in scenes]
        if lumens[0] is None:
            self._lumen_segments = self._lumen_radii = None
        else:
            n = max(len(r) for _, r in lumens)
            self._lumen_segments = jnp.asarray(
                np.stack(
                    [np.pad(sg, ((0, n - len(sg)), (0, 0), (0, 0)), constant_values=1e3) for sg, _ in lumens]
                ),
                jnp.float32,
            )
            self._lumen_radii = jnp.asarray(
                np.stack([np.pad(r, (0, n - len(r)), constant_values=-1.0) for _, r in lumens]), jnp.float32
            )
        # the target's centerline, for the geodesic distance of the shaping potential (and the scripted expert)
        paths = [
            None if cl is None else GeodesicPath(np.asarray(cl)[:, :3], np.asarray(t))
            for cl, t in zip(
                (sc.phantom.centerlines.get(self.target_name) for sc in scenes), self._targets, strict=True
            )
        ]
        #: per phantom (the pool's, in pool order; else the env's one) the path along its centerline to the
        #: target, None where the phantom has no centerline to the target
        self.target_paths: list[GeodesicPath | None] = paths
        self._path = paths[0]
        if config.shaping > 0 and any(p is None for p in paths):
            raise ValueError(
                f"NavConfig.shaping needs a centerline to the target {self.target_name!r}; phantom {phan.name!r} "
                f"has centerlines for {sorted(phan.centerlines)}; pass shaping=0 to train on eq. (1) alone"
            )
        self._paths = None if any(p is None for p in paths) else GeodesicPaths(paths)
        self._renderer = self.top_view_renderer() if config.obs_type in ("pixels", "both") else None
        self._backgrounds = None
        if self._renderer is not None and self.pool is not None:
            self._backgrounds = jnp.asarray(
                np.stack(
                    [
                        self._renderer.background_of(sc.phantom.visual_vertices, sc.phantom.visual_faces)
                        for sc in scenes
                    ]
                )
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
        return self.mj_model.nq + self.mj_model.nv + 6

    PROPRIO_SIZE = 5
    """Proprioception: slider position, cos and sin of the rotation, last action (2)."""

    @property
    def observation_shape(self) -> Any:
        """Shape of one observation."""
        img = (self.config.image_size, self.config.image_size, self.config.frame_stack)
        shape = {
            "state": (self.state_obs_size,),
            "pixels": img,
            "both": {"pixels": img, "state": (self.state_obs_size,)},
        }[self.config.obs_type]
        if self.config.proprio and self.config.obs_type != "state":
            shape = {
                **(shape if isinstance(shape, dict) else {"pixels": shape}),
                "proprio": (self.PROPRIO_SIZE,),
            }
        return shape

    @property
    def target_pos(self) -> jax.Array:
        """Position of the target (3,); a pool's: its first phantom's (per env: ``target_of(info["arch"])``)."""
        return self._target

    def target_of(self, arch: jax.Array | None) -> jax.Array:
        """The target (3,) of the pool's phantom ``arch`` (None: the env's one phantom)."""
        return self._target if arch is None else self._targets[arch]

    def _draw_arch(self, key: jax.Array) -> jax.Array | None:
        """The pool phantom of an episode reset with ``key`` (None without a pool): uniform over the pool."""
        if self.pool is None:
            return None
        return jax.random.randint(jax.random.fold_in(key, 1), (), 0, len(self.pool))

    def _geodesic(self, point: jax.Array, arch: jax.Array | None) -> jax.Array:
        """Geodesic distance of ``point`` to the target along the centerline of phantom ``arch``."""
        return self._path.distance(point) if arch is None else self._paths.distance(point, arch)

    def reset(self, rng: jax.Array, arch: jax.Array | int | None = None) -> State:
        """Straight catheter, slider at 0, insertion point displaced uniformly in a ball (deterministic per key).

        ``arch``: with a phantom pool, the pool index of this episode's phantom (an evaluation that covers the pool
        in turn); None: drawn from ``rng``, uniform over the pool. Later episodes of the env (auto-reset) draw
        theirs."""
        if arch is not None and self.pool is None:
            raise ValueError("reset(arch=...) needs a phantom pool (NavConfig.arch_pool or arch_pool_extra)")
        if isinstance(arch, int) and not 0 <= arch < len(self.pool):  # a traced index cannot be checked here
            raise ValueError(f"reset(arch={arch}): the pool has arches 0..{len(self.pool) - 1}")
        rng, k_reset, k_stagger = jax.random.split(rng, 3)
        mocap, qpos = self._initial_configuration(k_reset)
        if arch is None:
            arch = self._draw_arch(k_reset)
        else:
            arch = jnp.asarray(arch, jnp.int32)
        d = self.physics.reset(mocap, qpos, arch=arch)
        ro = self.physics.readout(d)
        zero = jnp.zeros((), jnp.float32)
        metrics = self._metrics(ro, arch, nan_actions=zero, diverged=zero, reward_success=zero)
        metrics.update(
            {"reward/distance": zero, "reward/eq1": zero, "reward/shaping": zero, "reward/force": zero}
        )
        obs, render_state = self._observe(ro, None, jnp.zeros(self.action_size, jnp.float32), arch)
        steps = jnp.zeros((), jnp.int32)
        if self.training and self.config.stagger_starts:
            steps = jax.random.randint(k_stagger, (), 0, self.episode_steps)
        info = {
            "rng": rng,
            "steps": steps,
            "truncation": zero,
            "terminated": zero,
            "final_obs": obs,
            "final_head": ro.head,
            "head": ro.head,
        }
        if arch is not None:
            info["arch"] = arch
        if render_state is not None:
            info["render_state"] = render_state
            info["final_render_state"] = render_state
        return State(data=d, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (``substeps`` physics steps with the same control), then auto-reset if done."""
        action = self._check_action(action)
        finite = jnp.all(jnp.isfinite(action))
        action = self.applied_action(action)
        arch = state.info.get("arch")
        d = self.physics.step(state.data, action, arch=arch)
        ro = self.physics.readout(d)

        diverged = ~ro.finite
        # head after this step, before any auto-reset (the last finite one if the step diverged)
        head = jnp.where(diverged, state.info["head"], ro.head)
        dist = jnp.linalg.norm(head - self.target_of(arch))
        success = (dist <= self.config.delta) & ~diverged
        eq1 = jnp.where(success, 10.0, -dist).astype(jnp.float32)  # the paper's reward, eq. (1)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        metrics = self._metrics(
            ro, arch, nan_actions=f32(~finite), diverged=f32(diverged), reward_success=f32(success)
        )
        # a training head outside the lumen ends its episode with a penalty (lumen_exit_penalty)
        exit_ends = jnp.zeros((), bool)
        exit_cost = jnp.zeros((), jnp.float32)
        if self.training and self.config.lumen_exit_penalty is not None:
            exit_ends = (metrics["head_outside_lumen"] > 0) & ~success & ~diverged
            exit_cost = f32(jnp.where(exit_ends, -self.config.lumen_exit_penalty, 0.0))
        shaping = jnp.zeros((), jnp.float32)
        if self.config.shaping > 0:
            phi_prev = -self._geodesic(state.info["head"], arch)
            # a terminal state's potential is 0 (so the shaped return differs from eq. (1)'s by -phi(s0) alone)
            phi = jnp.where(success | exit_ends, 0.0, -self._geodesic(head, arch))
            shaping = (self.config.shaping * (self.config.shaping_gamma * phi - phi_prev)).astype(jnp.float32)
        force_cost = jnp.zeros((), jnp.float32)
        if self.config.force_penalty > 0:
            force_cost = f32(-self.config.force_penalty * jnp.where(diverged, 0.0, metrics["wall_force"]))
        reward = eq1 + shaping + force_cost + exit_cost
        steps = state.info["steps"] + 1
        diverge_ends = diverged if self.config.divergence == "terminate" else jnp.zeros((), bool)
        terminated = success | diverge_ends | exit_ends
        timed_out = (steps >= self.episode_steps) if self.auto_reset else jnp.zeros((), bool)
        truncated = (timed_out | diverged) & ~terminated
        done = terminated | truncated

        metrics["reward/distance"] = jnp.where(success, 0.0, eq1).astype(jnp.float32)
        metrics["reward/eq1"] = eq1
        metrics["reward/shaping"] = shaping
        metrics["reward/force"] = force_cost
        obs, render_state = self._observe(ro, state.info.get("render_state"), action, arch)
        # a diverged state must not leak into observations: keep the last finite ones
        obs = jax.tree.map(lambda new, old: jnp.where(diverged, old, new), obs, state.obs)

        # the ended episode's bookkeeping; an auto-reset then replaces what belongs to the new episode
        info = {
            **state.info,
            "steps": steps,
            "truncation": f32(truncated),
            "terminated": f32(terminated),
            "final_obs": obs,
            "final_head": head,
            "head": head,
        }
        if render_state is not None:
            render_state = jnp.where(diverged, state.info["render_state"], render_state)
            info["render_state"] = info["final_render_state"] = render_state
        if not self.auto_reset:
            return State(data=d, obs=obs, reward=reward, done=f32(done), metrics=metrics, info=info)
        rng, k_reset = jax.random.split(state.info["rng"])
        reset_data, reset_ro, reset_arch = self._autoreset_candidate(k_reset)
        reset_obs, reset_render_state = self._observe(reset_ro, None, jnp.zeros_like(action), reset_arch)
        data = self.physics.where(done, reset_data, d)
        next_obs = jax.tree.map(lambda r, o: jnp.where(done, r, o), reset_obs, obs)
        info["rng"] = rng
        info["steps"] = jnp.where(done, 0, steps).astype(jnp.int32)
        info["head"] = jnp.where(done, reset_ro.head, head)
        if arch is not None:
            info["arch"] = jnp.where(done, reset_arch, arch)
        if render_state is not None:
            info["render_state"] = jnp.where(done, reset_render_state, render_state)
        return State(data=data, obs=next_obs, reward=reward, done=f32(done), metrics=metrics, info=info)

    def applied_action(self, action: jax.Array) -> jax.Array:
        """The action a step applies: non-finite entries zeroed, then clipped to [-1, 1]."""
        return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)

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

    def _initial_configuration(self, key: jax.Array) -> tuple[jax.Array, jax.Array | None]:
        """Mocap positions (nmocap, 3) with the mount displaced by the insertion offset, and qpos with the wire
        turned by the initial rotation (None: no rotation, the model's qpos0)."""
        k_dir, k_rad, k_rot = jax.random.split(key, 3)
        mocap = self._mocap0.at[self.scene.mount_mocap].add(self._insertion_offset(k_dir, k_rad))
        r = self.config.initial_rotation
        if r <= 0:
            return mocap, None
        rotation = jax.random.uniform(k_rot, (), jnp.float32, -r, r)
        return mocap, self._initial.qpos.at[self.scene.rotator_qpos].set(rotation)

    def _autoreset_candidate(self, key: jax.Array) -> tuple[Any, Readout, jax.Array | None]:
        """(physics state, readout, pool phantom) of a new episode for auto-reset, without a per-env
        ``mj_forward``.

        A reset catheter is the straight initial wire translated rigidly by the insertion offset and turned about
        its own axis by the initial rotation (which moves no capsule centre or axis of a straight wire), so its
        readout is the initial readout (computed once) plus the offset, with the turned qpos. The physics state
        carries no kinematics: the next step recomputes them. Same keys as ``reset(key)``, and the same
        observation up to float rounding (tested).
        """
        _, k_reset, _ = jax.random.split(key, 3)
        mocap, qpos = self._initial_configuration(k_reset)
        offset = mocap[self.scene.mount_mocap] - self._mocap0[self.scene.mount_mocap]
        ro = self._initial.translated(offset)
        if qpos is not None:
            ro = ro.replace(qpos=qpos)
        arch = self._draw_arch(k_reset)
        return self.physics.reset_unsettled(mocap, ro, qpos, arch=arch), ro, arch

    def state_observation(self, ro: Readout, arch: jax.Array | None = None) -> jax.Array:
        """State vector: qpos, qvel, head position, target position (float32; a pool: phantom ``arch``'s)."""
        return jnp.concatenate([ro.qpos, ro.qvel, ro.head, self.target_of(arch)]).astype(jnp.float32)

    def proprioception(self, ro: Readout, last_action: jax.Array) -> jax.Array:
        """Slider position (m), cos and sin of the rotation, last action (2): (5,) float32."""
        sc = self.scene
        rot = ro.qpos[sc.rotator_qpos]
        return jnp.stack(
            [ro.qpos[sc.slider_qpos], jnp.cos(rot), jnp.sin(rot), last_action[0], last_action[1]]
        ).astype(jnp.float32)

    def _observe(self, ro: Readout, prev_render_state, last_action: jax.Array, arch: jax.Array | None = None):
        """Observation and (for pixels) the compact render state (frame_stack, n_caps, 6) float16."""
        if self._renderer is None:
            return self.state_observation(ro, arch), None
        render_state = self.render_state_of(ro, prev_render_state)
        obs: Any = {"pixels": self.render_from_state(render_state, arch)}
        if self.config.obs_type == "both":
            obs["state"] = self.state_observation(ro, arch)
        if self.config.proprio:
            obs["proprio"] = self.proprioception(ro, last_action)
        return (obs["pixels"] if len(obs) == 1 else obs), render_state

    def render_state_of(self, ro: Readout, prev_render_state: jax.Array | None = None) -> jax.Array:
        """The compact render state (frame_stack, n_caps, 6) after ``ro``: ``ro``'s frame pushed onto
        ``prev_render_state``, or repeated ``frame_stack`` times when there is none (an episode's start)."""
        frame = self._renderer.capsule_state(ro.cath_pos, ro.cath_axis)
        if prev_render_state is None:
            return jnp.repeat(frame[None], self.config.frame_stack, axis=0)
        return jnp.concatenate([prev_render_state[1:], frame[None]], axis=0)

    def top_view_renderer(self):
        """A ``TopViewRenderer`` of this env's scene at ``image_size`` with its minimum wire width: the one pixel
        observations use (a new one for state-observation envs, e.g. to film them)."""
        if getattr(self, "_renderer", None) is not None:
            return self._renderer
        from mjxcath.render import TopViewRenderer

        size = self.config.image_size
        return TopViewRenderer(
            self.mj_model,
            self.scene.phantom,
            width=size,
            height=size,
            catheter_geoms=self.scene.catheter_geoms,
            min_radius_px=0.5 * self.config.min_wire_px,
        )

    def render_from_state(self, render_state: jax.Array, arch: jax.Array | None = None) -> jax.Array:
        """uint8 (H, W, frame_stack) image from a compact render state (frame_stack, n_caps, 6), over the
        background of the pool's phantom ``arch`` (None: the env's one phantom; a pool's first)."""
        if self._renderer is None:
            raise ValueError("render_from_state needs a pixel observation env (obs_type 'pixels' or 'both')")
        target = self.target_of(arch) if self.config.draw_target else None
        bg = None if self._backgrounds is None else self._backgrounds[0 if arch is None else arch]
        frames = jax.vmap(lambda s: self._renderer.draw(s, target_pos=target, background=bg))(render_state)
        return jnp.moveaxis(frames, 0, -1)

    def _metrics(self, ro: Readout, arch, *, nan_actions, diverged, reward_success) -> dict[str, jax.Array]:
        dist = jnp.linalg.norm(ro.head - self.target_of(arch))
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        bad = ~jnp.isfinite(dist)
        extra = {} if arch is None else {"arch": f32(arch)}
        return extra | {
            "distance": f32(jnp.where(bad, 0.0, dist)),
            "success": f32((dist <= self.config.delta) & ~bad),
            "wall_force": f32(jnp.nan_to_num(ro.wall_force)),
            "max_contact_force": f32(jnp.nan_to_num(ro.max_contact_force)),
            "force_proxy": f32(jnp.nan_to_num(ro.force_proxy)),
            "num_contacts": f32(ro.num_contacts),
            "head_outside_lumen": f32(self.outside_lumen(ro.head, arch) & ~bad),
            "contact_overflow": f32(ro.overflow),
            "nan_actions": nan_actions,
            "diverged": diverged,
            "reward/success": 10.0 * reward_success,
        }

    def outside_lumen(self, point: jax.Array, arch: jax.Array | None = None) -> jax.Array:
        """Whether ``point`` (3,) is farther from every lumen centerline segment than that segment's radius.

        The phantom's lumen segments (or, if it has none, its centerlines) define the lumen; a head outside it
        means the wire went through a wall or out of an open vessel end. False when the phantom has neither.
        ``arch``: the pool's phantom (None: the env's one phantom; a pool's first).
        """
        if self._lumen_segments is None:
            return jnp.zeros((), bool)
        k = 0 if arch is None else arch
        segs, radii = self._lumen_segments[k], self._lumen_radii[k]
        a, b = segs[:, 0], segs[:, 1]
        ab = b - a
        t = jnp.clip(
            jnp.sum((point - a) * ab, axis=1) / jnp.maximum(jnp.sum(ab * ab, axis=1), 1e-18), 0.0, 1.0
        )
        dist = jnp.linalg.norm(point - (a + t[:, None] * ab), axis=1)
        return jnp.all(dist > radii)


_OBJECT_OVERRIDES = {"catheter_config": "catheter", "phantom_obj": "phantom", "physics_config": "physics"}


def make(name: str = "navigate", **overrides: Any) -> CatheterNavigation:
    """Build a registered env: ``make("navigate", phantom="arch2", obs_type="state", num_envs=64, ...)``.

    Keyword arguments are ``NavConfig`` fields, plus ``catheter_config`` / ``phantom_obj`` / ``physics_config``
    (objects replacing the preset's catheter, the named phantom or the preset's physics) and ``training`` (a
    training env: its own episode cap and staggered starts)."""
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; registered envs: {sorted(ENVS)}")
    return ENVS[name](**overrides)


def _navigate(**overrides: Any) -> CatheterNavigation:
    env_fields = {f.name for f in dataclasses.fields(NavConfig)}
    unknown = set(overrides) - env_fields - set(_OBJECT_OVERRIDES) - {"training"}
    if unknown:
        raise TypeError(f"unknown NavConfig fields {sorted(unknown)}; valid: {sorted(env_fields)}")
    training = bool(overrides.pop("training", False))
    cfg = NavConfig(**{k: v for k, v in overrides.items() if k in env_fields})
    objects = {v: overrides[k] for k, v in _OBJECT_OVERRIDES.items() if k in overrides}
    return CatheterNavigation(cfg, training=training, **objects)


ENVS = {"navigate": _navigate}
