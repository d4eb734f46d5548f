"""scripts/device_parts.sh: the wheel parts for the GPU host, on fake wheel files (no download, < 1 s)."""

import os
import shutil
import subprocess
import tarfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WARP = "warp_lang-1.19.0-py3-none-manylinux_2_28_x86_64.whl"
# as ../shared/tools/gpu-wheels lays them out: warp and opencv split, the rest spread over the parts
FAKE_PARTS = {
    "p1": [WARP + ".p01", "pyyaml-6.0.4-cp312-cp312-manylinux2014_x86_64.whl"],
    "p2": [WARP + ".p00", "trimesh-5.2.5-py3-none-any.whl"],
    "p3": [
        "flax-0.12.8-py3-none-any.whl",
        "opencv_python_headless-5.1.0.95-cp37-abi3-manylinux_2_28_x86_64.whl.p00",
    ],
    "p4": [
        WARP + ".p02",
        "tensorstore-0.1.87-cp312-cp312-manylinux_2_28_x86_64.whl",
        "optax-0.2.9-py3-none-any.whl",
    ],
    "p5": [
        "matplotlib-3.11.2-cp312-cp312-manylinux2014_x86_64.whl",
        "mujoco_core-4.0.1-cp312-cp312-manylinux_2_28_x86_64.whl",
    ],
    "p6": [
        "mujoco-4.0.1-py3-none-any.whl",
        "pyopengl-4.0.0-py3-none-any.whl",
        "grpcio-1.86.0-cp312-cp312-manylinux2014_x86_64.whl",
    ],
}


@pytest.fixture
def fake_checkout(tmp_path):
    """A git checkout with the tree the tarball takes and fake wheel parts under .devwheels/parts."""
    if shutil.which("git") is None:
        pytest.skip("git not installed")
    repo = tmp_path / "repo"
    for d in ("mjxcath", "scripts"):
        (repo / d).mkdir(parents=True)
    (repo / "mjxcath" / "__init__.py").write_text("")
    shutil.copy(os.path.join(ROOT, "scripts", "device_parts.sh"), repo / "scripts")
    (repo / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    (repo / "README.md").write_text("x\n")
    for part, names in FAKE_PARTS.items():
        (repo / ".devwheels" / "parts" / part).mkdir(parents=True)
        for n in names:
            (repo / ".devwheels" / "parts" / part / n).write_bytes(n.encode())
    env = {
        **os.environ,
        "GIT_AUTHOR_NAME": "t",
        "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t",
        "GIT_COMMITTER_EMAIL": "t@t",
    }
    for cmd in (
        ["git", "init", "-q"],
        ["git", "add", "mjxcath", "scripts", "pyproject.toml", "README.md"],
        ["git", "commit", "-q", "-m", "x"],
    ):
        subprocess.run(cmd, cwd=repo, check=True, env=env)
    return repo


def run_script(repo):
    return subprocess.run(["bash", "scripts/device_parts.sh"], cwd=repo, capture_output=True, text=True)


def test_parts_hold_warp_pieces_in_order_and_skip_what_the_host_has(fake_checkout):
    r = run_script(fake_checkout)
    assert r.returncode == 0, r.stderr
    parts = {p: sorted(os.listdir(fake_checkout / ".gpu" / p)) for p in ("p1", "p2", "p3", "p4")}
    assert parts["p1"] == [WARP + ".p00"]
    assert parts["p2"] == [WARP + ".p01"]
    assert parts["p3"] == sorted([WARP + ".p02", FAKE_PARTS["p4"][1]])
    assert parts["p4"] == sorted(
        [
            "pyyaml-6.0.4-cp312-cp312-manylinux2014_x86_64.whl",
            "trimesh-5.2.5-py3-none-any.whl",
            "flax-0.12.8-py3-none-any.whl",
            "optax-0.2.9-py3-none-any.whl",
            "mujoco_core-4.0.1-cp312-cp312-manylinux_2_28_x86_64.whl",
            "mujoco-4.0.1-py3-none-any.whl",
            "pyopengl-4.0.0-py3-none-any.whl",
        ]
    )  # no matplotlib (the host has it), no opencv pieces, no grpcio, no tensorstore twice
    with tarfile.open(fake_checkout / ".gpu" / "src" / "src.tgz") as t:
        names = set(t.getnames())
    assert {"mjxcath/__init__.py", "scripts/device_parts.sh", "pyproject.toml", "README.md"} <= names


def test_missing_parts_and_a_fourth_warp_piece_are_errors_that_keep_the_old_parts(fake_checkout):
    shutil.rmtree(fake_checkout / ".devwheels")
    r = run_script(fake_checkout)
    assert r.returncode != 0 and "gpu-wheels" in r.stderr
    os.makedirs(fake_checkout / ".devwheels" / "parts" / "p1")
    for i in range(4):
        (fake_checkout / ".devwheels" / "parts" / "p1" / f"{WARP}.p0{i}").write_bytes(b"x")
    (fake_checkout / ".gpu").mkdir()
    (fake_checkout / ".gpu" / "kept").write_text("")
    r = run_script(fake_checkout)
    assert r.returncode != 0 and "more than 3 pieces" in r.stderr
    assert (fake_checkout / ".gpu" / "kept").exists()  # checked before the old parts are removed
