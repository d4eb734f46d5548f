"""Learners for mjxcath (DDPG, PPO), their one training loop and the pieces they share.

Shared, algorithm-agnostic modules:
  * ``config``: ``LoopConfig``, the run settings every learner takes (seed, budget, devices, log/eval/checkpoint
    intervals); the algorithms' configs hold only their hyper-parameters.
  * ``loop``: the host loop (``train``: placement, resume, donation, boundaries, export), the ``Learner``
    protocol and ``scan_chunk`` (a chunk of iterations on device).
  * ``networks``: ``NetworkConfig``, ``NatureCNN``, ``MLP``, ``ObsEncoder`` (uint8 leaf -> CNN with /255,
    float leaf -> MLP or identity, dict -> concat), ``PolicyNetwork`` (deterministic action =
    ``deterministic_action(out) = tanh(out[..., :A])``), ``QNetwork``, ``ValueNetwork``.
  * ``optim``: ``make_optimizer`` (Adam, optional global-norm clip, constant or scheduled learning rate).
  * ``acting``: batched reset/step, ``example_obs``, ``ObsCodec`` (compact pixel replay), ``Transition``,
    ``unroll``, on-device ``EpisodeStats``.
  * ``replay``: fixed-shape time-major ring buffer on device, uniform and n-step sampling.
  * ``evaluation``: ``make_evaluator(env, policy_apply, num_episodes, max_steps)`` -> jitted eval;
    ``make_value_profile`` -> the learner's value against the return-to-go along whole episodes.
  * ``logging``: ``progress_fn(step, metrics)`` callbacks (tqdm, CSV, TensorBoard),
    keys ``train/*``, ``eval/*``.
  * ``checkpoint``: orbax ``Checkpointer`` (restore skips a checkpoint that cannot be read), ``latest_checkpoint``,
    config JSON (``save_config``/``load_config``/``load_loop_config``).
  * ``guard``: the loop's finiteness check of losses and learner state (``NonFiniteError``).
  * ``export``: ``export_policy`` -> ``policy.npz`` for ``mjxcath.numpy_policy.NumpyPolicy``.

Algorithm package contract (``mjxcath.algos.ddpg``, ``mjxcath.algos.ppo``; brax's layout: ``config``,
``networks``, ``losses``, ``train``)::

    CONFIG_CLASS                       # the frozen hyper-parameter dataclass
    Learner.create(env, config, num_envs)   # a loop.Learner
    train(env, config, loop_config, *, run_dir=None, progress_fn=None, eval_env=None, resume=False)
        -> (policy_params, metrics)
    restore_policy(run_dir, env, step=None) -> (network_config, policy_params, output_size)  # for export
    restore_learner(run_dir, env, step=None) -> (learner, train_state)  # the whole state, e.g. its critic

``train`` runs ``loop_config.total_steps`` env steps (summed over parallel envs); with ``run_dir`` it writes
``config.json``, checkpoints under ``run_dir/checkpoints`` and ``policy.npz`` at the end; ``resume=True``
continues from the newest checkpoint in ``run_dir`` and ends with the same parameters as an uninterrupted run.
``progress_fn(step, metrics)`` receives ``train/*`` and ``eval/*`` floats. ``policy_params`` are the params of
a ``networks.PolicyNetwork(network_config, output_size)``, whose deterministic action ``tanh(out[..., :A])``
is what ``export.export_policy`` writes; ``metrics`` are the last reported metrics.
"""

from mjxcath.algos.networks import MLP, NatureCNN, NetworkConfig, ObsEncoder, PolicyNetwork, QNetwork

__all__ = [
    "MLP",
    "NatureCNN",
    "NetworkConfig",
    "ObsEncoder",
    "PolicyNetwork",
    "QNetwork",
    "ALGOS",
    "get_algo",
]

#: Algorithm name -> module path; modules follow the contract above.
ALGOS: dict[str, str] = {"ddpg": "mjxcath.algos.ddpg", "ppo": "mjxcath.algos.ppo"}


def get_algo(name: str):  # noqa: ANN201 (returns a module)
    """The algorithm module registered under ``name`` (imported lazily)."""
    import importlib

    if name not in ALGOS:
        raise ValueError(f"unknown algo {name!r}; available: {sorted(ALGOS)}")
    return importlib.import_module(ALGOS[name])
