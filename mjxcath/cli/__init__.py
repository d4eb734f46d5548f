"""Command-line entry points (``[project.scripts]`` in pyproject.toml), each a ``main(argv=None) -> int``:

* ``mjxcath-train`` (``train``): one tyro config tree: algorithm subcommand, env, loop, probe, run fields;
* ``mjxcath-eval`` (``evaluate``): Table III evaluation of run directories or policy files;
* ``mjxcath-export`` (``export``): ``policy.npz`` from a run's checkpoint;
* ``mjxcath-bench`` (``bench``): env throughput beside ``mujoco.rollout``;
* ``runs``: the run directory (``config.json`` with the whole config tree); ``process``: process-wide settings
  (XLA flags, GL backend, quiet MuJoCo Warp) that ``main()`` applies; ``evaluate`` also sets its OSMesa GL
  default on import, before MuJoCo is first imported (MuJoCo reads ``MUJOCO_GL`` then).
"""
