"""The import contract of pyproject.toml ([tool.importlinter]) holds: one-way layers, no cycles.

docs/architecture.md explains the layers; `lint-imports` in .ci/run checks the same contract.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def test_import_contract_holds():
    pytest.importorskip(
        "importlinter",
        reason="import-linter is not installed (pip install -e '.[dev]' installs it)",
    )
    # A fresh interpreter with this checkout first on the path, so the graph is of these files
    # (not of another install of nsp_env); no cache, so a stale graph cannot pass.
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    run = subprocess.run(
        [
            sys.executable,
            "-c",
            "from importlinter.cli import lint_imports_command; lint_imports_command()",
            "--no-cache",
            "--config",
            str(REPO / "pyproject.toml"),
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "0 broken" in run.stdout, run.stdout


def test_contract_names_every_package():
    """Every sub-package and top-level module of nsp_env is placed in a layer, so none escapes
    the contract (the entry-point alias crowd_v0 and the root package sit above all)."""
    tomllib = pytest.importorskip("tomllib")
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    (layers,) = [c["layers"] for c in config["contracts"] if c["type"] == "layers"]
    named = {m.strip() for layer in layers for m in layer.split("|")}
    root = REPO / "nsp_env"
    packages = {f"nsp_env.{p.name}" for p in root.iterdir() if p.is_dir() and any(p.glob("*.py"))}
    modules = {f"nsp_env.{p.stem}" for p in root.glob("*.py") if p.stem != "__init__"}
    unplaced = (packages | modules) - named - {"nsp_env.crowd_v0"}
    assert not unplaced, f"add these to a layer of pyproject.toml: {sorted(unplaced)}"
