"""Print the import graph's cycles and layer violations of nsp_env/ and policies/ (stdlib only).

Every ``import`` / ``from ... import`` counts, wherever it sits (inside functions too, as
import-linter counts them), except those under ``if TYPE_CHECKING:``. The layers are those of
pyproject.toml's import-linter contract. Usage, from the repo root:
``python .ci/import_graph.py [--edges]``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import tomllib

ROOTS = ("nsp_env", "policies")


def contract_layers(root: Path) -> list[list[str]]:
    """The layers of pyproject.toml's import-linter contract, highest first."""
    config = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["importlinter"]
    (layers,) = [c["layers"] for c in config["contracts"] if c["type"] == "layers"]
    return [[m.strip() for m in layer.split("|")] for layer in layers]


def modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under the roots."""
    found = {}
    for top in ROOTS:
        for path in sorted((root / top).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports (a submodule when ``from pkg import sub``)."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    out = set()
    tree = ast.parse(path.read_text(), str(path))
    # Imports under ``if TYPE_CHECKING:`` only serve annotations (the contract ignores them too).
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test).endswith("TYPE_CHECKING"):
            node.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            # ``from pkg import sub`` imports the submodule; ``from mod import name`` the module.
            targets = [
                f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in known else prefix
                for a in node.names
            ]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v: str) -> None:
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def package_of(module: str) -> str:
    """``nsp_env.env.simulator`` -> ``nsp_env.env``; top-level modules stay themselves."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "nsp_env" else parts[0]


def layer_of(module: str, layers: list[list[str]]) -> int | None:
    for rank, layer in enumerate(layers):
        if any(module == p or module.startswith(p + ".") for p in layer):
            return rank
    return None


def main() -> int:
    root = Path.cwd()
    known = modules(root)
    graph = {m: imports(m, p, known) for m, p in known.items()}
    if "--edges" in sys.argv:
        for m in sorted(graph):
            for t in sorted(graph[m]):
                print(f"{m} -> {t}")
    print("# module cycles")
    module_cycles = cycles(graph)
    for comp in module_cycles:
        print("  " + " <-> ".join(comp))
    print(f"  ({len(module_cycles)})")
    packages: dict[str, set[str]] = {}
    for m, targets in graph.items():
        packages.setdefault(package_of(m), set()).update(
            package_of(t) for t in targets if package_of(t) != package_of(m)
        )
    print("# package cycles (nsp_env.<sub> collapsed)")
    package_cycles = cycles(packages)
    for comp in package_cycles:
        print("  " + " <-> ".join(comp))
    print(f"  ({len(package_cycles)})")
    print("# upward imports (against the layers of pyproject.toml)")
    layers = contract_layers(root)
    upward = 0
    for m in sorted(graph):
        for t in sorted(graph[m]):
            a, b = layer_of(m, layers), layer_of(t, layers)
            if a is not None and b is not None and b < a:
                print(f"  {m} -> {t}")
                upward += 1
    print(f"  ({upward})")
    return 1 if module_cycles or upward else 0


if __name__ == "__main__":
    sys.exit(main())
