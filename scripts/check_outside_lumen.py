"""Count head-outside-lumen steps of the trained DDPG arch1 policy (first 400 control steps, 10 episodes).

python scripts/check_outside_lumen.py [SIM_PRESET EPISODES STEPS]   # default: nofluid_dt12 10 400
"""

import json
import sys
import time

import jax
import numpy as np

import mjxcath
from mjxcath.algos.acting import batched_reset, batched_step
from mjxcath.eval import load_policy

apply, params, meta = load_policy("results/ddpg_arch1_bca_s0_h200_njmax2000/policy.npz")

E, T = (int(sys.argv[2]), int(sys.argv[3])) if len(sys.argv) > 3 else (10, 400)
SIM = sys.argv[1] if len(sys.argv) > 1 else "nofluid_dt12"
env = mjxcath.make(
    "navigate", phantom="arch1", target="bca", obs_type="pixels", sim=SIM, njmax=2000, num_envs=E
)


@jax.jit
def run(state):
    def body(s, _):
        a = apply(params, s.obs)
        s = batched_step(env, s, a)
        return s, (s.metrics["head_outside_lumen"], s.done, s.metrics["success"], s.info["terminated"])

    return jax.lax.scan(body, state, None, length=T)


t0 = time.time()
s = jax.jit(lambda k: batched_reset(env, k, E))(jax.random.PRNGKey(0))
_, (out, done, succ, term) = run(s)
out, done, term = map(np.asarray, (out, done, term))
# only steps of each env's first episode
first_end = np.where(done.any(0), done.argmax(0), T)
mask = np.arange(T)[:, None] <= first_end[None, :]
res = {
    "episodes": E,
    "steps": T,
    "first_episode_ended_by_termination": int((term.max(0) > 0).sum()),
    "episodes_with_head_outside_lumen": int(((out * mask).max(0) > 0).sum()),
    "outside_steps_fraction": float((out * mask).sum() / mask.sum()),
    "wall_s": time.time() - t0,
    "command": "python scripts/check_outside_lumen.py " + " ".join(sys.argv[1:]),
    "sim": SIM,
    "device": str(jax.devices()[0]),
    "impl": env.impl,
}
print(json.dumps(res))
