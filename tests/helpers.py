"""Small shared builders for the tests: cheap scenes that compile fast on CPU, and the configs and checks of the
learners' probe runs."""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import mjxcath
from mjxcath.algos import loop, ppo
from mjxcath.algos.config import LoopConfig
from mjxcath.algos.ddpg import DDPGConfig, Learner
from mjxcath.algos.networks import NetworkConfig, PolicyNetwork, deterministic_action
from mjxcath.envs.probes import BanditEnv
from mjxcath.sim.phantoms import Phantom, TubeParams, make_tube
from mjxcath.sim.scene import add_phantom_visual


def load_script(name: str) -> Any:
    """``scripts/<name>.py`` imported as a module (the scripts are not a package)."""
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts", f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@functools.cache
def small_tube():
    """The test tube with fewer, coarser staves: fewer collision candidates, faster impl="jax" compiles."""
    return make_tube(TubeParams(n_around=8, spacing=0.012, stave_radius=0.002))


#: The paper's env: no initial rotation, eq. (1) alone, one image, the wire at its physical width.
PAPER_ENV = dict(initial_rotation=0.0, shaping=0.0, proprio=False, min_wire_px=0.0)


def tiny_env(impl: str = "c", **overrides) -> mjxcath.CatheterNavigation:
    """Tiny catheter (8 links, the ``tiny`` sim preset: CathSim options without fluid) in the small tube, with the
    paper's env options (``PAPER_ENV``) unless overridden."""
    kw = dict(impl=impl, sim="tiny", phantom_obj=small_tube(), **PAPER_ENV)
    kw.update(overrides)
    return mjxcath.make("navigate", **kw)


def tiny_jax_env(**overrides) -> mjxcath.CatheterNavigation:
    """``tiny_env`` under MJX ``impl="jax"``."""
    return tiny_env("jax", **overrides)


def poison_qvel(env: mjxcath.CatheterNavigation, data, index: int):
    """Batched physics state ``data`` with env ``index``'s joint velocities set to NaN (any backend)."""
    if env.impl == "c":
        import jax.numpy as jnp

        state = np.array(data.state)
        f64 = state.view(np.float64)
        nq = env.mj_model.nq
        f64[index, 1 + nq : 1 + nq + env.mj_model.nv] = np.nan  # mjSTATE_FULLPHYSICS: time, qpos, qvel, ...
        return data.replace(state=jnp.asarray(state))
    return data.replace(qvel=data.qvel.at[index].set(np.nan))


def build_render_test_scene(
    phantom: Phantom | None = None,
    num_links: int = 30,
    camera_pos: tuple[float, float, float] = (-0.01, 0.03, 0.2),
    fovy: float = 45.0,
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    radius: float = 0.0005,
    half_length: float = 0.00075,
    pitch: float = 0.002,
) -> mujoco.MjModel:
    """A small stand-alone scene with the project's naming, for render tests and comparisons.

    ``top_camera`` (identity orientation, looking down -z), the phantom's visual mesh as ``phantom_visual``
    (contype/conaffinity 0), a chain of ``num_links`` capsules ``cath_geom000..`` along +y from ``base_pos``
    (two hinges, x and y, per link), the ``head`` site at the last capsule's centre and one site per target.
    """
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.worldbody.add_camera(name="top_camera", pos=list(camera_pos), fovy=fovy)
    if phantom is not None:  # geom group 0 and MuJoCo's default site colour
        add_phantom_visual(
            spec, phantom, group=0, rgba=(0.8, 0.3, 0.3, 1.0), target_rgba=(0.5, 0.5, 0.5, 1.0)
        )
    parent = spec.worldbody.add_body(
        name="catheter_mount", pos=list(base_pos), quat=[0.5**0.5, -(0.5**0.5), 0, 0]
    )
    for i in range(num_links):
        body = parent.add_body(name=f"cath_link{i:03d}", pos=[0, 0, 0 if i == 0 else pitch])
        if i > 0:
            for ax in ([1.0, 0, 0], [0, 1.0, 0]):
                body.add_joint(type=mujoco.mjtJoint.mjJNT_HINGE, axis=ax, pos=[0, 0, -0.5 * pitch])
        body.add_geom(
            name=f"cath_geom{i:03d}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[radius, half_length, 0],
            mass=1e-5,
            rgba=[0.1, 0.1, 0.1, 1.0],
        )
        if i == num_links - 1:
            body.add_site(name="head", pos=[0, 0, 0], size=[radius, 0, 0])
        parent = body
    return spec.compile()


def refused(capsys: Any, main: Callable[[list[str]], Any], argv: list[str]) -> tuple[int | str | None, str]:
    """Run a CLI ``main(argv)`` that must exit: ``(exit code, "code stdout stderr")`` (pytest's ``capsys``)."""
    import pytest

    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    return exc.value.code, f"{exc.value.code} {out.out} {out.err}"


def corrupt_checkpoint(run_dir: str, step: int) -> None:
    """Truncate every data file of checkpoint ``step`` of ``run_dir`` to a few bytes (a disk that lost them)."""
    import os

    root = os.path.join(run_dir, "checkpoints", str(step))
    hit = 0
    for folder, _, files in os.walk(root):
        if os.path.basename(folder) == "d":
            for name in files:
                with open(os.path.join(folder, name), "r+b") as f:
                    f.truncate(8)
                hit += 1
    assert hit, f"no data files under {root}"


def read_tensorboard_scalars(tb_dir: str) -> dict[str, list[tuple[int, float]]]:
    """The scalars TensorBoard shows for ``tb_dir``: ``{tag: [(step, value), ...]}`` in file order, with its
    purge rule applied (a ``SessionLog.START`` event at step S hides earlier events at steps >= S)."""
    import os
    import struct

    from tensorboardX.proto import event_pb2

    files = []
    for name in sorted(os.listdir(tb_dir)):  # TensorBoard's order
        if not name.startswith("events."):
            continue
        events = []
        with open(os.path.join(tb_dir, name), "rb") as f:
            while header := f.read(12):
                (length,) = struct.unpack("<Q", header[:8])
                data = f.read(length)
                f.read(4)  # the data's crc
                events.append(event_pb2.Event.FromString(data))
        files.append(events)
    shown: list[tuple[str, int, float]] = []
    for events in files:
        for ev in events:
            if ev.HasField("session_log") and ev.session_log.status == ev.session_log.START:
                shown = [s for s in shown if s[1] < ev.step]
            for v in ev.summary.value:
                shown.append((v.tag, int(ev.step), float(v.simple_value)))
    out: dict[str, list[tuple[int, float]]] = {}
    for tag, step, value in shown:
        out.setdefault(tag, []).append((step, value))
    return out


def no_offscreen_gl(exc: BaseException) -> None:
    """MuJoCo's offscreen renderer could not start (``exc``): fail under CI (``CI`` set: ``.ci/run`` installs
    OSMesa, so its absence is a broken CI machine), skip on a developer machine with how to install it."""
    import os

    import pytest

    what = f"no offscreen OpenGL for MuJoCo's renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}"
    if os.environ.get("CI"):
        pytest.fail(
            f"{what}; CI must run the renderer comparisons: install OSMesa (apt-get install libosmesa6)"
        )
    pytest.skip(f"{what}; to run these tests install OSMesa: apt-get install libosmesa6")


# ---- learners on probe envs ----

LOOP_FIELDS = frozenset(f.name for f in dataclasses.fields(LoopConfig))


def ddpg_configs(**kw: Any) -> tuple[DDPGConfig, LoopConfig]:
    """``(DDPGConfig, LoopConfig)`` from one set of keywords (each goes to the config that has the field)."""
    algo = {k: v for k, v in kw.items() if k not in LOOP_FIELDS}
    run = {k: v for k, v in kw.items() if k in LOOP_FIELDS}
    return DDPGConfig(**algo), LoopConfig(**run)


#: DDPG on the 1-step bandit: 16 envs for 600 iterations, one update each, no discounting.
DDPG_BANDIT: dict[str, Any] = dict(
    num_envs=16,
    total_steps=16 * 600,
    log_every=16 * 600,
    eval_every=0,
    eval_episodes=256,
    eval_max_steps=1,
    updates_per_iteration=1,
    batch_size=128,
    replay_size=16 * 200,
    warmup_steps=16 * 10,
    learning_starts=16 * 10,
    gamma=0.0,
    noise_std=0.3,
    tau=0.05,
    actor_lr=1e-3,
    critic_lr=1e-3,
    actor_network=NetworkConfig(hidden=(64, 64)),
    critic_network=NetworkConfig(hidden=(64, 64)),
)


def ddpg_probe_configs(**overrides: Any) -> tuple[DDPGConfig, LoopConfig]:
    """``ddpg_configs`` of ``DDPG_BANDIT`` with ``overrides``."""
    return ddpg_configs(**{**DDPG_BANDIT, **overrides})


def ddpg_bandit_error(env: BanditEnv, cfg: DDPGConfig, run: LoopConfig, params: Any) -> float:
    """Mean distance of the deterministic DDPG policy ``params`` from the bandit's optimum a*(c) over a 9 x 9
    grid of contexts in [-1, 1]^2."""
    learner = Learner.create(env, cfg, run.num_envs)
    policy = loop.make_policy_apply(learner.policy_network, learner.policy_output_size, env.action_size)
    grid = jnp.stack(jnp.meshgrid(jnp.linspace(-1, 1, 9), jnp.linspace(-1, 1, 9)), -1).reshape(-1, 2)
    err = jnp.linalg.norm(policy(params, grid) - env.optimal_action(grid), axis=-1)
    return float(err.mean())


#: PPO that trains in seconds on CPU: 4-step unrolls, 2 minibatches, 2 epochs, one hidden layer of 32.
PPO_SMALL = ppo.PPOConfig(
    unroll_length=4,
    num_minibatches=2,
    num_epochs=2,
    policy_network=NetworkConfig(hidden=(32,)),
    value_network=NetworkConfig(hidden=(32,)),
)
#: A two-layer CNN encoder for 12 x 12 probe images.
TINY_CNN = NetworkConfig(
    cnn_channels=(8, 8), cnn_kernels=(3, 3), cnn_strides=(2, 1), cnn_dense=32, hidden=(32,)
)
#: PPO on the 1-step bandit (64 envs x 8 steps for 30 iterations, no checkpoints or periodic evaluation).
PPO_BANDIT = ppo.PPOConfig(
    unroll_length=8,
    num_minibatches=4,
    num_epochs=4,
    learning_rate=1e-3,
    entropy_cost=1e-4,
    policy_network=NetworkConfig(hidden=(64, 64)),
    value_network=NetworkConfig(hidden=(64, 64)),
)
PPO_BANDIT_LOOP = LoopConfig(
    total_steps=64 * 8 * 30, num_envs=64, log_every=64 * 8, eval_every=0, checkpoint_every=0
)


def leaves_equal(a: Any, b: Any) -> bool:
    """Whether two pytrees have the same leaves, exactly."""
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def scale_head(policy_params: Any, factor: float) -> Any:
    """Policy params with the output layer scaled (it is initialised near zero)."""
    inner = dict(policy_params["params"])
    inner["head"] = jax.tree.map(lambda x: x * factor, inner["head"])
    return {"params": inner}


def ppo_policy_action(config: ppo.PPOConfig, params: Any, obs: Any, action_size: int) -> jax.Array:
    """Deterministic action of the params ``ppo.train`` returns, through the shared PolicyNetwork."""
    out = PolicyNetwork(config.policy_network, 2 * action_size).apply(params, obs)
    return deterministic_action(out, action_size)


def assert_ppo_solves_bandit(config: ppo.PPOConfig, run: LoopConfig) -> dict[str, float]:
    """Train PPO on the 1-step bandit: the deterministic policy's RMS distance from the optimum a*(c) over 256
    random contexts is below 0.2 and the evaluation and training episode rewards are above -0.05 (a uniformly
    random policy scores about -1.1). Returns the final metrics."""
    env = BanditEnv()
    params, metrics = ppo.train(env, config, run)
    obs = jax.random.uniform(jax.random.PRNGKey(3), (256, 2), minval=-1.0, maxval=1.0)
    err = np.linalg.norm(
        np.asarray(ppo_policy_action(config, params, obs, 2) - env.optimal_action(obs)), axis=-1
    )
    rms = np.sqrt(np.mean(err**2))
    assert rms < 0.2, rms
    assert metrics["eval/episode_reward"] > -0.05 and metrics["train/episode_reward"] > -0.05, metrics
    return metrics
