"""pyproject.toml declares what the code imports: the core dependencies what ``mjxcath`` needs, extras what only
some entry points and scripts need (a missing one is an ImportError naming its extra), and constraints.txt pins a
set inside every declared range."""

from __future__ import annotations

import ast
import glob
import os
import re
import sys
import tomllib

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Import name -> distribution, where they differ.
DIST = {
    "cv2": "opencv-python-headless",
    "orbax": "orbax-checkpoint",
    "warp": "warp-lang",
    "yaml": "pyyaml",
    "mujoco_playground": "playground",
}
#: Local modules imported by tests (scripts/ is put on sys.path by the tests that need it).
LOCAL = {"mjxcath", "helpers", "tests"} | {
    os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(ROOT, "scripts", "*.py"))
}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _project() -> dict:
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        return tomllib.load(f)["project"]


def _names(reqs: list[str]) -> set[str]:
    return {_norm(Requirement(r).name) for r in reqs}


def _extra(name: str) -> set[str]:
    """The distributions an extra installs, its references to other mjxcath extras followed."""
    extras = _project()["optional-dependencies"]
    out: set[str] = set()
    for r in map(Requirement, extras[name]):
        out |= {d for e in r.extras for d in _extra(e)} if _norm(r.name) == "mjxcath" else {_norm(r.name)}
    return out


def _imports(pattern: str) -> dict[str, set[str]]:
    """``{distribution: {"top" | "lazy"}}`` of the third-party imports in the files matching ``pattern``: at
    module level or inside a function."""
    found: dict[str, set[str]] = {}
    for path in glob.glob(os.path.join(ROOT, pattern), recursive=True):
        tree = ast.parse(open(path).read())
        lazy = {id(n) for f in ast.walk(tree) if isinstance(f, ast.FunctionDef) for n in ast.walk(f)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top in sys.stdlib_module_names or top in LOCAL or top == "__future__":
                    continue
                found.setdefault(_norm(DIST.get(top, top)), set()).add("lazy" if id(node) in lazy else "top")
    return found


def test_every_import_is_declared() -> None:
    core = _names(_project()["dependencies"])
    extras = set().union(*(_extra(e) for e in _project()["optional-dependencies"]))
    for dist, where in _imports("mjxcath/**/*.py").items():
        assert dist in core or (where == {"lazy"} and dist in extras), (dist, where)
    for dist in _imports("scripts/*.py"):
        assert dist in core | extras, dist
    for dist in _imports("tests/*.py"):
        assert dist in core | _extra("test"), dist


def test_optional_packages_are_extras_and_only_reached_through_mjxcath_extras() -> None:
    """matplotlib, imageio and OpenCV are not core dependencies; mjxcath and the scripts import them through
    ``mjxcath.extras`` (which names the extra when one is missing), never with a bare import statement."""
    from mjxcath.extras import OPTIONAL

    core = _names(_project()["dependencies"])
    assert "scipy" in core and not {"matplotlib", "imageio", "opencv-python-headless"} & core
    for module, (dist, extra) in OPTIONAL.items():
        assert _norm(dist) in _extra(extra), (module, extra)
        for pattern in ("mjxcath/**/*.py", "scripts/*.py"):
            assert _norm(dist) not in _imports(pattern), (module, pattern)
    assert {"matplotlib", "imageio"} <= _extra("test")  # the test suite draws filmstrips and plots


def test_constraints_pin_a_set_inside_every_declared_range() -> None:
    pins = {}
    with open(os.path.join(ROOT, "constraints.txt")) as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if line:
                name, version = line.split("==")
                pins[_norm(name)] = Version(version)
    project = _project()
    reqs = [
        *project["dependencies"],
        *(r for e in ("media", "render-compare", "test") for r in project["optional-dependencies"][e]),
    ]
    for r in map(Requirement, reqs):
        if _norm(r.name) == "mjxcath":
            continue
        assert _norm(r.name) in pins, f"{r.name} is not pinned in constraints.txt"
        assert r.specifier.contains(pins[_norm(r.name)]), (
            f"constraints.txt pins {r.name} {pins[_norm(r.name)]}, outside {r}"
        )


def test_a_missing_extra_is_an_import_error_naming_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: os.PathLike
) -> None:
    import numpy as np

    from mjxcath.eval.media import save_filmstrip, write_video

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(
        ImportError,
        match=r"a filmstrip needs matplotlib, which is not installed: pip install 'mjxcath\[media\]'",
    ):
        save_filmstrip(str(tmp_path / "s.png"), np.zeros((2, 8, 8), np.uint8), np.zeros(2))
    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v3", None)
    with pytest.raises(
        ImportError, match=r"needs imageio, which is not installed: pip install 'mjxcath\[media\]'"
    ):
        write_video(str(tmp_path / "v.gif"), np.zeros((2, 8, 8), np.uint8))
    from mjxcath.cli import evaluate

    with pytest.raises(
        SystemExit, match=r"--media \(filmstrips and GIFs\) needs .*pip install 'mjxcath\[media\]'"
    ):
        evaluate.main([str(tmp_path / "policy.npz"), "--media", str(tmp_path / "m")])
