"""Drive the catheter by keyboard: push/pull and rotate at the proximal end, as a surgeon does.

    python scripts/teleop.py --phantom arch2 --record demos/arch2_0.npz        # MuJoCo's viewer window
    python scripts/teleop.py --keys "w*4 .*30 d*2 .*40" --record demo.npz        # no window: a scripted sequence

Keys (``mjxcath.eval.teleop``): w/s or up/down push/pull harder by a notch, d/a or right/left rotate, space
holds still, x stops the rotation, r starts a new episode, q quits. The command is held between presses and the
env steps at its control rate. Each step prints the distance to the target and the wall force (the viewer shows
them too). ``--record FILE`` writes everything driven as a demonstration (``mjxcath.algos.demos``: the replay
format, observations of ``--obs-type``). Without a display (or with ``--keys``) the key sequence is played
through the same control code: ``.`` is a step with no key.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence

from mjxcath.cli import process

#: GLFW key codes of MuJoCo's viewer -> the key names of ``mjxcath.eval.teleop``.
GLFW_KEYS = {265: "up", 264: "down", 262: "right", 263: "left", 32: "space"}


def _hud(info: dict) -> str:
    return (
        f"step {info['steps']:4d}  distance {1000 * info['distance']:6.1f} mm  wall force {info['wall_force']:6.2f} N"
        f"  return {info['return']:8.2f}"
        + ("  SUCCESS" if info["success"] else "")
        + ("  (ended)" if info["done"] else "")
    )


def play_keys(session, keys: Sequence[str], quiet: bool = False) -> list[dict]:
    """Each key (``.``: none) then one env step; ``r`` resets, ``q`` stops. Returns the per-step displays."""
    shown = []
    for key in keys:
        if key != ".":
            what = session.control.press(key)
            if what == "quit":
                break
            if what == "reset":
                session.reset()
                continue
        info = session.step()
        shown.append(info)
        if not quiet:
            print(_hud(info))
    return shown


def run_viewer(session) -> None:
    """MuJoCo's passive viewer: keys through its callback, the wire's state copied in every control step."""
    import mujoco
    import mujoco.viewer

    m = session.env.mj_model
    d = mujoco.MjData(m)
    pending: list[str] = []

    def on_key(code: int) -> None:
        name = GLFW_KEYS.get(code) or (chr(code).lower() if 32 < code < 127 else None)
        if name is not None:
            pending.append(name)

    with mujoco.viewer.launch_passive(m, d, key_callback=on_key) as viewer:
        while viewer.is_running():
            t0 = time.monotonic()
            for key in pending[:]:
                pending.remove(key)
                try:
                    what = session.control.press(key)
                except ValueError:
                    continue  # the viewer's own keys
                if what == "quit":
                    return
                if what == "reset":
                    session.reset()
            info = session.step()
            d.qpos[:], d.mocap_pos[:] = session.qpos_mocap()
            mujoco.mj_forward(m, d)
            hud = _hud(info)
            if hasattr(viewer, "set_texts"):
                viewer.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPLEFT, "teleop", hud))
            print("\r" + hud, end="", flush=True)
            viewer.sync()
            time.sleep(max(0.0, session.env.dt - (time.monotonic() - t0)))
    print()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--phantom", default="arch1", help="phantom name or a CathSim file PATH/phantomN.xml")
    ap.add_argument("--sim", default="nofluid_stiff")
    ap.add_argument(
        "--impl", default=None, help="physics backend (default: warp on a GPU, MuJoCo C otherwise)"
    )
    ap.add_argument("--obs-type", default="pixels", choices=("state", "pixels", "both"))
    ap.add_argument("--max-episode-steps", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--notch", type=float, default=0.25, help="command change per key press")
    ap.add_argument(
        "--keys", default=None, help='play this key sequence instead of a window, e.g. "w*4 .*30 d*2"'
    )
    ap.add_argument("--record", default=None, help="write what was driven as a demonstration (.npz)")
    args = ap.parse_args(argv)
    if args.keys is None:  # a window: MuJoCo's viewer picks its own GL (GLFW)
        process.set_cpu_xla_flags()
        process.quiet_warp()
    else:
        process.setup(gl="egl")

    from mjxcath.envs import NavConfig
    from mjxcath.envs.navigation import CatheterNavigation
    from mjxcath.eval.teleop import KeyControl, TeleopSession, parse_keys

    nav = NavConfig(
        phantom=args.phantom, sim=args.sim, impl=args.impl, obs_type=args.obs_type,
        max_episode_steps=args.max_episode_steps,
    )  # fmt: skip
    session = TeleopSession(CatheterNavigation(nav), seed=args.seed, control=KeyControl(notch=args.notch))
    try:
        if args.keys is not None:
            play_keys(session, parse_keys(args.keys))
        elif not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
            raise SystemExit(
                "teleop: no display for the viewer; pass --keys SEQUENCE to drive without a window"
            )
        else:
            run_viewer(session)
    except ValueError as exc:
        raise SystemExit(f"teleop: {exc}") from None
    if args.record and session.steps:
        print(
            f"wrote {session.save(args.record)} ({len(session.steps)} steps, {session.episodes} episodes ended)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
