"""The package's import graph: no module imports itself through others (every import counts, those
inside functions too: a deferred import is a cost choice, not a licence for a circle), and the gRPC
adapter imports no FastAPI or Starlette. The graph is read from the source (ast), so the test sees
what the code says, not what one run happened to import."""

from __future__ import annotations

import ast
from pathlib import Path

import lipsync
import pytest

ROOT = Path(lipsync.__file__).resolve().parent
GENERATED = ("lipsync.api.proto.",)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {
    module_name(p): p for p in sorted(ROOT.rglob("*.py")) if not module_name(p).startswith(GENERATED)
}


def _resolve(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from ... import`` names (PEP 328: level 1 is the current package)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str) -> set[str]:
    """Every module of the ``lipsync`` package (or outside it) that ``module``'s source imports."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, path.name == "__init__.py", node)
            for a in node.names:  # ``from pkg import submodule`` imports the submodule
                sub = f"{target}.{a.name}"
                out.add(sub if sub in MODULES else target)
    return out


def internal_graph() -> dict[str, set[str]]:
    return {m: {t for t in imports(m) if t in MODULES and t != m} for m in MODULES}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (its modules in order, the first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state:
                found = visit(t)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_walk_sees_the_package() -> None:
    g = internal_graph()
    assert {"lipsync.core.service", "lipsync.api.http.app", "lipsync.api.grpc.server"} <= set(g)
    assert "lipsync.core.prepare" in g["lipsync.core.service"]  # a relative import, resolved
    assert "lipsync.api.wire" in g["lipsync.api.grpc.stream"]


def test_find_cycle_finds_one() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle() -> None:
    cycle = find_cycle(internal_graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle or [])


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m.startswith("lipsync.api.grpc")))
def test_grpc_imports_no_http_framework(module: str) -> None:
    """Directly or through other lipsync modules."""
    graph = internal_graph()
    seen, todo = {module}, [module]
    while todo:
        m = todo.pop()
        bad = sorted(t for t in imports(m) if t.split(".")[0] in ("fastapi", "starlette"))
        assert not bad, f"{module} imports {bad} (through {m})"
        for t in graph[m] - seen:
            seen.add(t)
            todo.append(t)
