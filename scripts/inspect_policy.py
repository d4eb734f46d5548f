"""What an exported policy outputs at the env's reset observations: actions and the head output before the tanh.

    python scripts/inspect_policy.py runs/ddpg_arch1_bca_s2/policy.npz --phantom arch1 --resets 8
    python scripts/inspect_policy.py runs/ppo_arch1_bca_s1/policy.npz --json out.json

A deterministic actor (DDPG) whose pre-tanh output is far outside [-3, 3] is saturated: tanh's slope there is
below 0.01 (at |x| = 10 below 1e-8), so the actor gradient through it is gone and exploration noise added after
the tanh cannot move a clipped action. For a PPO policy the head is ``[loc, std_raw]``; the script also shows
the mode ``tanh(loc)`` and the std ``softplus(std_raw) + 1e-3`` it samples with (brax's ``NormalTanhDistribution``).
Numpy only for the policy (``mjxcath.numpy_policy``); the env (MJX) renders the observations.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from mjxcath.cli.process import set_cpu_xla_flags


def summarize(policy: Any, obs: Any) -> dict[str, Any]:
    """Per action dimension, over a batch of observations: pre-tanh head output (mean/min/max), the action, the
    share of saturated observations and, for a policy with a distribution (``output_size == 2 A``), its std."""
    import numpy as np

    from mjxcath.algos.ddpg import SATURATED_PREACT
    from mjxcath.eval import has_distribution, tanh_normal_std

    raw = np.asarray(policy.raw(obs), np.float64)
    raw = raw.reshape(-1, raw.shape[-1])
    a = policy.action_size
    pre = raw[:, :a]
    act = np.tanh(pre)
    std = np.asarray(tanh_normal_std(raw.astype(np.float32), a)) if has_distribution(policy.meta) else None
    out: dict[str, Any] = {"observations": int(raw.shape[0]), "action_size": a, "dims": []}
    for i in range(a):
        d = {
            "pre_tanh_mean": float(pre[:, i].mean()),
            "pre_tanh_min": float(pre[:, i].min()),
            "pre_tanh_max": float(pre[:, i].max()),
            "action_mean": float(act[:, i].mean()),
            "saturated_share": float((np.abs(pre[:, i]) > SATURATED_PREACT).mean()),
        }
        if std is not None:  # PPO: [loc, std_raw]
            d["std_mean"] = float(std[:, i].mean())
        out["dims"].append(d)
    out["saturated"] = any(d["saturated_share"] > 0.5 for d in out["dims"])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", help="an exported policy.npz")
    ap.add_argument("--phantom", default="arch1")
    ap.add_argument("--target", default="bca")
    ap.add_argument("--sim", default=None, help="simulation preset (default: the training default)")
    ap.add_argument("--resets", type=int, default=4, help="reset observations (PRNG keys 0..N-1)")
    ap.add_argument("--json", default=None, help="also write the summary here")
    a = ap.parse_args(argv)
    if a.resets < 1:
        ap.error("--resets must be >= 1")
    set_cpu_xla_flags()
    import jax
    import numpy as np

    import mjxcath
    from mjxcath.algos.acting import batched_reset
    from mjxcath.algos.ddpg import SATURATED_PREACT
    from mjxcath.eval import obs_type_of
    from mjxcath.numpy_policy import NumpyPolicy

    try:
        policy = NumpyPolicy(a.policy)
    except (ValueError, OSError, KeyError) as exc:
        raise SystemExit(f"inspect_policy.py: {a.policy} is not a readable policy.npz ({exc})") from None
    obs_type = obs_type_of(policy.meta)
    kw = {"sim": a.sim} if a.sim else {}
    env = mjxcath.make(
        "navigate", phantom=a.phantom, target=a.target, obs_type=obs_type, num_envs=a.resets, **kw
    )
    state = jax.jit(lambda k: batched_reset(env, k, a.resets))(jax.random.PRNGKey(0))
    obs = jax.tree.map(np.asarray, state.obs)
    res = summarize(policy, obs)
    res.update(policy=a.policy, phantom=a.phantom, target=a.target, sim=a.sim or "default", obs_type=obs_type)
    for i, d in enumerate(res["dims"]):
        name = ["push/pull", "rotate"][i] if res["action_size"] == 2 else f"action {i}"
        std = f", std {d['std_mean']:.3f}" if "std_mean" in d else ""
        print(
            f"{name}: pre-tanh {d['pre_tanh_mean']:+.3f} [{d['pre_tanh_min']:+.3f}, {d['pre_tanh_max']:+.3f}], "
            f"action {d['action_mean']:+.4f}{std}, saturated in {100 * d['saturated_share']:.0f} % of "
            f"{res['observations']} reset observations"
        )
    if res["saturated"]:
        print(
            f"saturated: |pre-tanh| > {SATURATED_PREACT:g} (tanh' < 0.01): no actor gradient through the tanh"
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
