"""Manual control of the navigation env, independent of any window: keys -> commands -> env steps -> a recorded
demonstration. ``scripts/teleop.py`` puts a window (MuJoCo's viewer) or a key sequence in front of it.

Keys (``KEYS``): ``w`` / ``s`` (or ``up`` / ``down``) push / pull harder by one notch, ``d`` / ``a`` (or
``right`` / ``left``) rotate, ``space`` holds still (both commands 0), ``x`` stops the rotation only, ``r``
starts a new episode, ``q`` quits. A command stays until changed, as a surgeon's hands hold the wire: the env
steps with the current command at its control rate whatever the keyboard does.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxcath.algos.demos import save_demo, stack_steps
from mjxcath.envs.navigation import CatheterNavigation

#: key -> (command index, direction); index 0 push/pull, 1 rotate.
NOTCH_KEYS = {
    "w": (0, 1.0),
    "up": (0, 1.0),
    "s": (0, -1.0),
    "down": (0, -1.0),
    "d": (1, 1.0),
    "right": (1, 1.0),
    "a": (1, -1.0),
    "left": (1, -1.0),
}
KEYS = (*NOTCH_KEYS, "space", "x", "r", "q")


@dataclasses.dataclass
class KeyControl:
    """The held command ``action`` ([push/pull, rotate] in [-1, 1]) that key presses change by ``notch``."""

    notch: float = 0.25
    action: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2, np.float32))

    def press(self, key: str) -> str | None:
        """Apply one key; returns ``"reset"`` or ``"quit"`` for those keys, else None. Unknown keys are
        ``ValueError``s naming the keys there are."""
        key = key.lower()
        if key in NOTCH_KEYS:
            i, sign = NOTCH_KEYS[key]
            self.action[i] = np.clip(self.action[i] + sign * self.notch, -1.0, 1.0)
        elif key in (" ", "space"):
            self.action[:] = 0.0
        elif key == "x":
            self.action[1] = 0.0
        elif key in ("r", "q"):
            return {"r": "reset", "q": "quit"}[key]
        else:
            raise ValueError(f"unknown key {key!r}; keys: {', '.join(KEYS)}")
        return None


def parse_keys(sequence: str) -> list[str]:
    """A scripted key sequence: keys separated by spaces or commas, ``KEY*N`` for N presses (``w*4 d . .``);
    ``.`` is a step with no key."""
    keys: list[str] = []
    for tok in sequence.replace(",", " ").split():
        name, _, count = tok.partition("*")
        keys += [name] * (int(count) if count else 1)
    return keys


class TeleopSession:
    """One env driven by a ``KeyControl``; records every transition of the current episode.

    ``step()`` advances one control step with the held command and returns what a display shows: distance to
    the target (m), wall force (N), the episode's eq. (1) return so far, its step count and whether it ended.
    ``save(path)`` writes the recorded episode(s) as a demonstration (``mjxcath.algos.demos``)."""

    def __init__(self, env: CatheterNavigation, seed: int = 0, control: KeyControl | None = None) -> None:
        self.env, self.control = env, control or KeyControl()
        self._reset = jax.jit(jax.vmap(env.reset))
        self._step = jax.jit(jax.vmap(env.step))
        self._rng = jax.random.PRNGKey(seed)
        self.steps: list[dict[str, Any]] = []
        self.episodes = 0
        self.reset()

    def reset(self) -> None:
        """A new episode (the command is kept)."""
        self._rng, k = jax.random.split(self._rng)
        self.state = self._reset(k[None])
        self.episode_return, self.episode_steps, self.ended = 0.0, 0, False

    def step(self) -> dict[str, float]:
        """One control step with the held command (a new episode first if the last one ended)."""
        if self.ended:
            self.reset()
        obs = jax.tree.map(lambda x: np.asarray(x[0]), self.state.obs)
        action = np.asarray(self.env.applied_action(jnp.asarray(self.control.action)))
        self.state = self._step(self.state, jnp.asarray(action)[None])
        s, info = self.state, self.state.info
        done = float(s.done[0])
        self.steps.append(
            {
                "obs": obs,
                "action": action,
                "reward": float(s.reward[0]),
                "done": done,
                "terminated": float(info["terminated"][0]),
                "next_obs": jax.tree.map(lambda x: np.asarray(x[0]), info["final_obs"]),
            }
        )
        self.episode_return += float(s.metrics["reward/eq1"][0])
        self.episode_steps += 1
        self.ended = done > 0
        self.episodes += int(self.ended)
        return {
            "distance": float(s.metrics["distance"][0]),
            "wall_force": float(s.metrics["wall_force"][0]),
            "return": self.episode_return,
            "steps": self.episode_steps,
            "success": float(s.metrics["success"][0]),
            "done": done,
        }

    def qpos_mocap(self) -> tuple[np.ndarray, np.ndarray]:
        """The current joint positions and mocap positions (for a 3-D viewer's ``MjData``)."""
        d = self.state.data
        return np.asarray(d.qpos[0], np.float64), np.asarray(d.mocap_pos[0], np.float64)

    def save(self, path: str, who: str = "keyboard") -> str:
        """Write every recorded step as one demonstration file."""
        meta = {"env": dataclasses.asdict(self.env.config), "source": who, "episodes_ended": self.episodes}
        return save_demo(path, stack_steps(self.steps), meta)
