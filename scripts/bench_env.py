"""Env throughput beside ``mujoco.rollout``: ``python scripts/bench_env.py --impl c --batch-sizes 1 2 8 32 128``
(the same as ``mjxcath-bench``; see ``mjxcath/cli/bench.py``)."""

from mjxcath.cli.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
