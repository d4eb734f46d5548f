"""Manual control (``mjxcath.eval.teleop``, ``scripts/teleop.py``) through a scripted key sequence, and the
demonstration file it records (``mjxcath.algos.demos``), on MuJoCo C with the 8-link test wire."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from mjxcath.algos.demos import load_demo
from mjxcath.eval.teleop import KeyControl, parse_keys


def test_keys_move_the_held_command_by_notches_and_clip() -> None:
    c = KeyControl(notch=0.25)
    for k in ["w", "w", "up", "d"]:
        assert c.press(k) is None
    np.testing.assert_allclose(c.action, [0.75, 0.25])
    for k in ["w"] * 5 + ["left"] * 3:
        c.press(k)
    np.testing.assert_allclose(c.action, [1.0, -0.5])  # push clipped at 1
    c.press("x")
    np.testing.assert_allclose(c.action, [1.0, 0.0])
    c.press("space")
    np.testing.assert_allclose(c.action, [0.0, 0.0])
    assert c.press("r") == "reset" and c.press("q") == "quit"
    with pytest.raises(ValueError, match="unknown key 'z'; keys: w, up"):
        c.press("z")
    assert parse_keys("w*3, . d*2") == ["w", "w", "w", ".", "d", "d"]


def test_a_scripted_session_drives_the_wire_and_records_a_demonstration(tmp_path, capsys) -> None:
    sys.path.insert(0, "scripts")
    try:
        import teleop
    finally:
        sys.path.remove("scripts")
    demo = str(tmp_path / "demo.npz")
    argv = ["--sim", "tiny", "--impl", "c", "--obs-type", "state", "--max-episode-steps", "6"]
    assert teleop.main([*argv, "--keys", "w*4 . . d . . .", "--record", demo]) == 0
    out = capsys.readouterr().out
    assert (
        out.count("distance") == 10
        and "(ended)" in out
        and f"wrote {demo} (10 steps, 1 episodes ended)" in out
    )
    rows, meta = load_demo(demo)
    assert meta["env"]["sim"] == "tiny" and meta["source"] == "keyboard"
    assert rows.action.shape == (10, 1, 2) and rows.obs.shape == rows.next_obs.shape
    np.testing.assert_allclose(rows.action[:, 0, 0], [0.25, 0.5, 0.75, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(rows.action[:, 0, 1], [0, 0, 0, 0, 0, 0, 0.25, 0.25, 0.25, 0.25])
    assert rows.done[:, 0].tolist() == [0, 0, 0, 0, 0, 1, 0, 0, 0, 0]  # the 6-step cap, then a new episode
    assert rows.next_obs[5, 0, 0] > rows.obs[0, 0, 0] + 0.01  # the slider pushed in
    assert rows.obs[6, 0, 0] == 0.0  # the new episode starts at the insertion point
    assert np.all(np.isfinite(rows.reward))
    with pytest.raises(SystemExit, match="unknown key 'z'"):
        teleop.main([*argv, "--keys", "w z"])
