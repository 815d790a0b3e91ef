"""The house rules as tests: ruff and mypy stay clean on the package and the clients, and the pure
model code imports no web, gRPC or GL code."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = ["control", "shape", "appearance", "rigs", "phones.py", "labels", "corpus.py", "segments.py",
        "errors.py", "bundle.py", "resample.py", "streaming.py"]
FORBIDDEN = ("fastapi", "starlette", "uvicorn", "grpc", "pyrender", "OpenGL")


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.skipif(shutil.which("ruff") is None, reason="ruff is not installed")
def test_ruff_is_clean() -> None:
    r = _run("ruff", "check", ".", "--output-format", "concise")
    assert r.returncode == 0, r.stdout + r.stderr


def test_mypy_is_clean() -> None:
    pytest.importorskip("mypy")
    r = _run(sys.executable, "-m", "mypy", "service", "clients")
    assert r.returncode == 0, r.stdout + r.stderr


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("entry", PURE)
def test_pure_model_code_imports_no_web_grpc_or_gl(entry: str) -> None:
    base = ROOT / "service" / "lipsync" / entry
    files = sorted(base.rglob("*.py")) if base.is_dir() else [base]
    assert files
    for f in files:
        bad = _imports(f) & set(FORBIDDEN)
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"
