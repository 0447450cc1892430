"""The compiled module is found from the source tree, and a stale or missing build is reported."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def _copy_tree(tmp_path: Path) -> Path:
    dst = tmp_path / "repo"
    shutil.copytree(ROOT / "regnet", dst / "regnet", ignore=shutil.ignore_patterns("_C*.so", "__pycache__"))
    shutil.copytree(ROOT / "csrc", dst / "csrc")
    return dst


def _run(cwd: Path, code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=120)


def test_source_tree_import_finds_the_built_kernels(tmp_path):
    repo = _copy_tree(tmp_path)
    r = _run(repo, "import regnet, regnet.ops as o, torch; print(o.furthest_point_sample(torch.zeros(1,4,3), 2).tolist())")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[[0, 0]]"


def test_stale_build_is_reported(tmp_path):
    repo = _copy_tree(tmp_path)
    with open(repo / "csrc" / "fps.cpp", "a") as f:
        f.write("\n// edited after the build\n")
    r = _run(repo, "from regnet import RegNet")  # the kernels load on first use of the API
    assert r.returncode != 0
    assert "stale" in r.stderr and "pip install ." in r.stderr


def test_missing_build_is_reported(tmp_path):
    repo = _copy_tree(tmp_path)
    code = (
        "import importlib.metadata as m\n"
        "def nf(name): raise m.PackageNotFoundError(name)\n"
        "m.distribution = nf\n"
        "from regnet import RegNet\n"
    )
    r = _run(repo, code)
    assert r.returncode != 0
    assert "were not found" in r.stderr and "pip install ." in r.stderr
