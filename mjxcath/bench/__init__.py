"""Measurements behind the benchmark scripts (the scripts parse options and call these).

* ``factor``: the factorisation benchmark (``scripts/bench_factor.py``): ``FactorArgs``, ``Variant``, ``plan``,
  ``run``; its MJX ``impl="warp"`` measurement is ``factor_gpu``, its MuJoCo C side ``rollout``;
* ``profile``: the per-stage profile of one batched physics step (``scripts/profile_step.py``): ``ProfileArgs``,
  ``ProfileConfig``, ``profile_sim``, ``run``; its timing tree is ``stages``;
* ``tables``: the Markdown reports and the JSON/Markdown writers of both;
* ``rollout``: ``mujoco.rollout`` helpers shared with ``mjxcath-bench`` (start states, held controls).

Layer: above ``sim``, ``render``, ``envs`` and ``algos`` (it imports them; none of them imports it); the command
line (``mjxcath.cli``) and the scripts sit above it.
"""
